# otter-emb-tiny with a convolutional stem, trained with the default's recipe (dense objective, then the
# linear shape and word-shape terms) in 40 + 45 minutes (size=tiny-conv-scratch, then size=tiny-conv):
# the encoder-scaling sweep's smaller point beside emb_small_conv (conf/experiment/encoder_scaling.yaml).
defaults: [{/schema/encoder@_here_: base}, _self_]
name: emb_tiny_conv
kind: embedded
model: otter-emb-tiny-conv
pretrained: shipped  # the safetensors shipped in otter_exp/assets, checksum-verified
readout: attn
image_size: 96
feature_dim: 64
