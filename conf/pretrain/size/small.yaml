# The linear-patch small encoder (conf/encoder/emb_small.yaml), the default until 2026-12-21 (now emb_small_conv);
# the paper's tables and the scaling sweep are measured on it.
name: small
model: otter-emb-small
steps: 4000  # upper bound; max_minutes ends the (clock-scheduled) cosine first on 2 shared cores
batch_size: 128
lr: 1.0e-3
weight_decay: 0.1
max_minutes: 60
