# OTTER-L (paper Table 4): 8 layers, 8 heads, MLP 768, the base pooled widths: 25,516,986 trainable
# parameters with ViT-L/14. The same model at every scale.
defaults: [{/schema/policy@_here_: base}, _self_]
name: large
n_layers: 8
n_heads: 8
mlp_dim: 768
