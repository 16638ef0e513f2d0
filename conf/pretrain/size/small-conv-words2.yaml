# The shipped default 2026-12-22 11:00-12:15 (sha256 133c668c...): size=small-conv-long-words trained on for
# 70 minutes with the same recipe on a fresh draw of the corpus (seed 1, 100k new images). Those weights
# had seen their 100k images ~7 times, and their shape zero-shot on the held-out colour-shape
# combinations was 0.13 against 0.75 on seen ones, the mark of conjunctions learned by heart. New images
# ask for shape over the same world. On a fresh clone, restore the init file from the commit that
# shipped it (git show c4aee69:otter_exp/assets/weights/otter-emb-small-conv.safetensors > <init path>, sha256 444debcc...), or
# regenerate it with the manifest's chain (the lineage is matched by checksum).
name: small-conv-words2
model: otter-emb-small-conv
init: data_cache/pretrain/runs/small-conv-long-words/otter-emb-small-conv.safetensors  # sha256 444debcc...
corpus_path: data_cache/pretrain/train_s1
corpus_seed: 1
shape_classes: linear
shape_weight: 5.0
word_shape_weight: 1.0
steps: 20000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 3.0e-4
weight_decay: 0.1
max_minutes: 70
