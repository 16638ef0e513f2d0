# Stage 1 of the tiny conv-stem encoder (issue 17 item 7, the scaling sweep's tiny point): the default's
# recipe (size=small-conv-scratch, then the shape and word-shape terms) compressed into 85 minutes on one
# core; stage 2 is size=tiny-conv.
name: tiny-conv-scratch
model: otter-emb-tiny-conv
steps: 20000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 1.0e-3
weight_decay: 0.1
max_minutes: 40
