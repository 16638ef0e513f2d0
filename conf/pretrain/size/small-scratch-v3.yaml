# The control of size=small-conv-scratch: the linear-patch otter-emb-small from scratch with the same
# recipe, corpus (version 3) and minutes, run beside it (one thread each), so that the stem is the one
# difference (docs/encoder.md, "A convolutional stem").
name: small-scratch-v3
model: otter-emb-small
steps: 4000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 1.0e-3
weight_decay: 0.1
max_minutes: 50
