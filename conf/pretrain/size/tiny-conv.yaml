# Stage 2 of the tiny conv-stem encoder, shipped as otter-emb-tiny-conv: size=tiny-conv-scratch's weights
# trained on with the default's shape recipe (linear shape head at weight 5, the word-shape term), as
# size=small-conv-shape / small-conv-long-words did for the default in 35 + 90 + 50 minutes.
name: tiny-conv
model: otter-emb-tiny-conv
init: data_cache/pretrain/runs/tiny-conv-scratch/otter-emb-tiny-conv.safetensors
shape_classes: linear
shape_weight: 5.0
word_shape_weight: 1.0
steps: 20000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 5.0e-4
weight_decay: 0.1
max_minutes: 45
