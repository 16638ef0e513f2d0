# size=small-conv-shape continued for 90 more minutes with the same recipe (shape asked for hard, weight 5):
# its shape term was still falling when the 35-minute run ended (2.6 of 3.58 nats), so this measures what
# more object views buy. Its sibling size=small-conv-shape10 doubles the shape weight from the same weights.
name: small-conv-shape-long
model: otter-emb-small-conv
init: data_cache/pretrain/runs/small-conv-shape/otter-emb-small-conv.safetensors
shape_classes: linear
shape_weight: 5.0
steps: 20000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 5.0e-4
weight_decay: 0.1
max_minutes: 90
