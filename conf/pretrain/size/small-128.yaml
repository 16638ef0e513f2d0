# otter-emb-small at 128 x 128 px (16 x 16 patches of 8 px; issue 17: an object covers ~1.8x the
# pixels it has at 96 px), fine-tuned from the shipped 96-px otter-emb-small, its position
# embeddings interpolated to the larger grid, on its own 128-px corpus.
name: small-128
model: otter-emb-small-128
image_size: 128
corpus_path: data_cache/pretrain/train128
init: otter-emb-small
steps: 4000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 5.0e-4
weight_decay: 0.1
max_minutes: 40
