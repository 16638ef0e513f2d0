# otter-emb-base trained on, from its shipped weights (28 minutes, 42k images, 0.42 epochs), with the same
# dense recipe, so that base has seen about as many images as the shipped small (172k, 1.72 epochs) before
# the encoder-scaling rows compare them (issue 16; docs/encoder.md). A fresh warmup + clock-scheduled
# cosine at a fine-tune's rate; ships over otter-emb-base.
name: base-cont
model: otter-emb-base
init: shipped
steps: 4000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 4.0e-4
weight_decay: 0.1
max_minutes: 70
