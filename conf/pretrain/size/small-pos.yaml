# otter-emb-small fine-tuned 30 minutes from its shipped weights with the position terms of the dense
# objective on (offset read and Eq. 4 attention centre, weight 1 each; docs/encoder.md).
name: small-pos
model: otter-emb-small-pos
init: otter-emb-small
offset_weight: 1.0
centre_weight: 1.0
steps: 4000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 3.0e-4
weight_decay: 0.1
max_minutes: 30
