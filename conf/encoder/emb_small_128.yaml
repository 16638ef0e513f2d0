# otter-emb-small at 128 px (16 x 16 patches): the 96-px default fine-tuned at a larger image, so that
# small objects cover more patches (issue 17, docs/encoder.md "Resolution").
defaults: [{/schema/encoder@_here_: base}, _self_]
name: emb_small_128
kind: embedded
model: otter-emb-small-128
pretrained: shipped  # the safetensors shipped in otter_exp/assets, checksum-verified
readout: attn
image_size: 128
feature_dim: 96
