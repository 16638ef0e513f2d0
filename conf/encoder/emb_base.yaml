# Embedded CLIP-style encoder pretrained on the synthetic captioned world (otter_exp/pretrain).
defaults: [{/schema/encoder@_here_: base}, _self_]
name: emb_base
kind: embedded
model: otter-emb-base
pretrained: shipped  # the safetensors shipped in otter_exp/assets, checksum-verified
readout: attn  # X_attn, the paper's readout: densely aligned by the dense objective (docs/encoder.md)
image_size: 96
feature_dim: 192
