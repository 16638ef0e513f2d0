defaults: [{/schema/encoder@_here_: base}, _self_]
name: vitb16
kind: open_clip
model: ViT-B-16
pretrained: openai
image_size: 224
feature_dim: 512
