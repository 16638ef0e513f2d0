defaults: [{/schema/encoder@_here_: base}, _self_]
name: vitl14
kind: open_clip
model: ViT-L-14
pretrained: openai
image_size: 224
feature_dim: 768
