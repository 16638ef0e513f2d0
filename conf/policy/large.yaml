# OTTER-L: 8 layers, 8 heads, MLP 768: 25,516,986 params with ViT-L/14.
defaults: [{/schema/policy@_here_: base}, _self_]
name: large
n_layers: 8
n_heads: 8
mlp_dim: 768
