# Not trained in the shipping sessions for lack of CPU time; reproducible with size=base
# (patch 8, width 192, 6 layers: about 4x the small model's FLOPs per image).
name: base
model: otter-emb-base
steps: 3000
batch_size: 128
lr: 5.0e-4
weight_decay: 0.1
max_minutes: 120
