# otter-emb-base trained on again from its shipped weights (118k images: 42k + 76k, size=base-cont), with the
# same dense recipe, until it has seen about as many images as the shipped small (172k), so that the
# encoder-scaling rows compare the sizes at equal images as well as at their FLOPs (issue 16). The training
# corpus is version 3 by now (containers in object colours, pretrain/scenes.py); the small it is compared
# with saw version 2 (docs/encoder.md, "Training cost" and "Containers of object colours").
name: base-cont2
model: otter-emb-base
init: shipped
steps: 4000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 3.0e-4
weight_decay: 0.1
max_minutes: 52
