# otter-emb-small with a convolutional stem in place of its linear patch embedding (models/embedded.ConvStem;
# docs/encoder.md "A convolutional stem"): initialised from the shipped small (every tensor but the stem),
# fine-tuned with the object shape read on (train.shape_classes=linear). Its control is size=small-shape:
# the same fine-tune of the linear-patch small.
name: small-conv
model: otter-emb-small-conv
init: otter-emb-small
shape_classes: linear
steps: 8000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 5.0e-4
weight_decay: 0.1
max_minutes: 25
