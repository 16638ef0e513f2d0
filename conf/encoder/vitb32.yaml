defaults: [{/schema/encoder@_here_: base}, _self_]
name: vitb32
kind: open_clip
model: ViT-B-32
pretrained: openai
image_size: 224
feature_dim: 512
