# OTTER base: 4 layers, 8 heads, MLP 512 (paper Table 4): 11,790,522 params with ViT-L/14.
defaults: [{/schema/policy@_here_: base}, _self_]
name: base
n_layers: 4
n_heads: 8
mlp_dim: 512
