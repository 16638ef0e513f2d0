# The shipped default since 2026-12-22 12:15 (sha256 4ac05cd5...; 81.7% / 79.8% in the main job,
# results/main_job_conv_shape "words3"): size=small-conv-words2 (sha256 133c668c...) trained on
# with the same recipe on a third draw of the corpus (seed 2, 100k new images): the second draw moved the
# same-colour pointing (EOT 0.84 -> 0.88 / 0.78 -> 0.83) and the same-colour layouts of the main job
# (24/63 -> 30/63). This run asks whether a third draw keeps moving them. On a fresh clone, restore the
# init file from the commit that shipped it (git show 3bab3f6:otter_exp/assets/weights/otter-emb-small-conv.safetensors > <init path>,
# sha256 133c668c...), or regenerate it with the manifest's chain.
name: small-conv-words3
model: otter-emb-small-conv
init: data_cache/pretrain/runs/small-conv-words2/otter-emb-small-conv.safetensors  # sha256 133c668c...
corpus_path: data_cache/pretrain/train_s2
corpus_seed: 2
shape_classes: linear
shape_weight: 5.0
word_shape_weight: 1.0
steps: 20000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 3.0e-4
weight_decay: 0.1
max_minutes: 50
