# otter-emb-small with a convolutional stem (models/embedded.ConvStem), trained from scratch with the
# shipped small's recipe (size=small: lr 1e-3, batch 128, text shape classes), given the minutes that
# bring it to about the shipped small's 172k images at the stem's ~25% lower rate: the fair comparison
# docs/encoder.md ("A convolutional stem") left for a from-scratch run. On corpus version 3.
name: small-conv-scratch
model: otter-emb-small-conv
steps: 4000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 1.0e-3
weight_decay: 0.1
max_minutes: 50
