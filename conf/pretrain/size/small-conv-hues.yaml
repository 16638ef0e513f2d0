# The shipped default (size=small-conv-words4, sha256 b4cd51a9...) trained on with the same recipe plus
# the shape term on repainted copies (pretrain/recolour.py): 32 images of each 128-image batch repainted
# in off-catalog hues, weight 5 (the shape term's own weight). Why: the held-out colour-shape
# combinations stayed at 0.13 over four corpus draws, each read as the nearest shape the corpus shows in
# that colour. A fifth draw (seed 4) of the corpus, 50 minutes. Measured 2026-12-24 (results/encoder_recolour):
# held-out combinations 0.13 -> 0.47, other shapes -0.02-0.04; main job 82.5% / 71.4% against words4's 86.7% /
# 78.0% over 3 seeds: not shipped.
name: small-conv-hues
model: otter-emb-small-conv
# size=small-conv-words4's weights (sha256 b4cd51a9...; the run of 2026-12-24 said `init: shipped` while they were
# the shipped file). On a fresh clone: git show 6b194e7:otter_exp/assets/weights/otter-emb-small-conv.safetensors
# > <this path>, or regenerate it with the manifest's chain.
init: data_cache/pretrain/runs/small-conv-words4/otter-emb-small-conv.safetensors
corpus_path: data_cache/pretrain/train_s4
corpus_seed: 4
shape_classes: linear
shape_weight: 5.0
word_shape_weight: 1.0
recolour_images: 32
recolour_weight: 5.0
steps: 20000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 3.0e-4
weight_decay: 0.1
max_minutes: 50
