# otter-emb-small fine-tuned from its shipped weights with the object shape read on
# (train.shape_classes=linear: a linear head on each object's pooled patch feature against its shape,
# plus the text-classed term), the rest of the dense recipe unchanged (docs/encoder.md, "Shape").
# Its control is otter-emb-small-pos: a 30-minute fine-tune from the same weights without it.
name: small-shape
model: otter-emb-small
init: shipped
shape_classes: linear
steps: 8000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 5.0e-4
weight_decay: 0.1
max_minutes: 25
