# The shipped default (size=small-conv-shape-long) trained on with the word-shape term (version 3,
# train.word_shape_weight): the same term from the 35-minute weights (size=small-conv-words) put the
# instruction's shape word on the target in 0.88 of the robot's same-colour frames (0.78 shipped) and
# split the shape words' features (cosine 0.85 -> 0.49). On a fresh clone, restore the init file from the
# commit that shipped it (git show d24746c:otter_exp/assets/weights/otter-emb-small-conv.safetensors > <init path>,
# sha256 ba026cb7...), or regenerate it with the manifest's chain (the lineage is matched by checksum).
name: small-conv-long-words
model: otter-emb-small-conv
init: data_cache/pretrain/runs/small-conv-shape-long/otter-emb-small-conv.safetensors
shape_classes: linear
shape_weight: 5.0
word_shape_weight: 1.0
steps: 20000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 5.0e-4
weight_decay: 0.1
max_minutes: 50
