# otter-emb-small with a convolutional stem (docs/encoder.md "A convolutional stem"): the same transformer,
# its patch embedding replaced by stride-2 3x3 convolutions so that sub-patch objects keep their shape.
# The default encoder since 2026-12-21 (conf/config.yaml). Its shipped weights (2026-12-22): the chain
# size=small-conv-scratch, -shape, -shape-long (the shape asked for hard; 636k images), -long-words (the
# word-shape term, 157k), -words2, -words3 and -words4 (three fresh corpus draws, 269k + 201k + 194k):
# 86.7% / 78.0% in the main job against emb_small's 65.4% / 58.3% (results/main_job_conv_shape;
# weights.json "regenerate").
defaults: [{/schema/encoder@_here_: base}, _self_]
name: emb_small_conv
kind: embedded
model: otter-emb-small-conv
pretrained: shipped  # the safetensors shipped in otter_exp/assets, checksum-verified
readout: attn
image_size: 96
feature_dim: 96
