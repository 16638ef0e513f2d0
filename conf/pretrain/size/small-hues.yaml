# otter-emb-small fine-tuned from its shipped weights on corpus version 3, whose bowls and plates take
# the world's container hues, object colours included (pretrain/scenes.CONTAINER_HUES): the shipped
# encoder had never seen a red plate and selected it for "the red cube" (docs/encoder.md, "Containers
# of object colours"). The shipped recipe otherwise (dense objective, text shape classes).
name: small-hues
model: otter-emb-small
init: shipped
steps: 6000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 3.0e-4
weight_decay: 0.1
max_minutes: 35
