# The shipped default (size=small-conv-words4, sha256 b4cd51a9...) trained on with the same recipe plus
# the shape term on repainted copies (pretrain/recolour.py): 32 images of each 128-image batch repainted
# in off-catalog hues, weight 5 (the shape term's own weight). Why: the held-out colour-shape
# combinations stayed at 0.13 over four corpus draws, each read as the nearest shape the corpus shows in
# that colour. A fifth draw (seed 4) of the corpus, 50 minutes.
name: small-conv-hues
model: otter-emb-small-conv
init: shipped  # size=small-conv-words4's weights (sha256 b4cd51a9...)
corpus_path: data_cache/pretrain/train_s4
corpus_seed: 4
shape_classes: linear
shape_weight: 5.0
word_shape_weight: 1.0
recolour_images: 32
recolour_weight: 5.0
steps: 20000  # upper bound; max_minutes ends the (clock-scheduled) cosine first
batch_size: 128
lr: 3.0e-4
weight_decay: 0.1
max_minutes: 50
