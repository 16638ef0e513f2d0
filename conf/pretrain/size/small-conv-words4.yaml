# The shipped default since 2026-12-22 14:50 (sha256 b4cd51a9...; 86.7% [82.4, 91.0] / 78.0% [71.7, 84.2]
# in the main job, results/main_job_conv_shape "words4"): size=small-conv-words3 (sha256 4ac05cd5...;
# 81.7% / 79.8%) trained on with the same recipe on a fourth draw of the corpus (seed 3, 100k new
# images, 194k seen in 50 minutes). The main job's same-colour layouts went 33 -> 41 of 63; zero-shot
# shape on robot-unseen objects moved 0.78 -> 0.79 only (the earlier draws: ~+0.07 each). On a fresh
# clone, restore the init file from the commit that shipped it (git show b8a5207:otter_exp/assets/weights/otter-emb-small-conv.safetensors > <init path>,
# sha256 4ac05cd5...), or regenerate it with the manifest's chain.
name: small-conv-words4
model: otter-emb-small-conv
init: data_cache/pretrain/runs/small-conv-words3/otter-emb-small-conv.safetensors  # sha256 4ac05cd5...
corpus_path: data_cache/pretrain/train_s3
corpus_seed: 3
shape_classes: linear
shape_weight: 5.0
word_shape_weight: 1.0
steps: 20000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 3.0e-4
weight_decay: 0.1
max_minutes: 50
