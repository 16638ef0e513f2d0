# Not trained in the shipping session for lack of CPU time; reproducible with size=base.
name: base
model: otter-emb-base
steps: 3000
batch_size: 128
lr: 5.0e-4
weight_decay: 0.1
max_minutes: 120
