# The control of size=small-conv-shape: the linear-patch small of size=small-scratch-v3 fine-tuned with the
# same recipe (linear shape head, shape weight 5, lr 5e-4, 35 minutes).
name: small-scratch-shape
model: otter-emb-small
init: data_cache/pretrain/runs/small-scratch-v3/otter-emb-small.safetensors
shape_classes: linear
shape_weight: 5.0
steps: 8000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 5.0e-4
weight_decay: 0.1
max_minutes: 35
