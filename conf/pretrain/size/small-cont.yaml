# otter-emb-small trained on, from its shipped weights (40 minutes, 172k images), for 60 more minutes of
# the same dense recipe: does more pretraining give the image tower the shape it lacks (same-colour
# pointing 0.53, docs/encoder.md)? The control for base-cont. A fresh warmup + clock-scheduled cosine at
# a fine-tune's rate; ships over otter-emb-small only if its metrics say so (run it with ship=false).
name: small-cont
model: otter-emb-small
init: shipped
steps: 8000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 5.0e-4
weight_decay: 0.1
max_minutes: 60
