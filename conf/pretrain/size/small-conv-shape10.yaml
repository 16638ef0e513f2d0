# size=small-conv-shape continued for 90 more minutes at twice its shape weight (10): the sibling of
# size=small-conv-shape-long (same weights, minutes and lr, weight 5), so the pair says whether the weight
# or the number of object views limits shape.
name: small-conv-shape10
model: otter-emb-small-conv
init: data_cache/pretrain/runs/small-conv-shape/otter-emb-small-conv.safetensors
shape_classes: linear
shape_weight: 10.0
steps: 20000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 5.0e-4
weight_decay: 0.1
max_minutes: 90
