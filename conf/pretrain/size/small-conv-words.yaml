# size=small-conv-shape trained on with the instruction's shape word and EOT asked to pick their shape among
# the batch's centroids of the objects' patch features of their colour (train.word_shape_weight,
# pretrain/train.word_shape_loss):
# the conv-stem tower's objects name their shape 0.60 of the time in the robot's frames, but its shape
# words stay 0.89 cosine-similar across shapes and the policy still picks a same-colour distractor about
# half the time (docs/encoder.md). Its control is size=small-conv-shape-long: the same weights and recipe
# without the word term, for 90 minutes.
name: small-conv-words
model: otter-emb-small-conv
init: data_cache/pretrain/runs/small-conv-shape/otter-emb-small-conv.safetensors
shape_classes: linear
shape_weight: 5.0
word_shape_weight: 1.0
steps: 20000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 5.0e-4
weight_decay: 0.1
max_minutes: 25
