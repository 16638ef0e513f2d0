# OTTER (paper Table 4): 4 layers, 8 heads, MLP 512, pooled widths 64 / 32 / 64 per readout, pooler MLP
# 512: 11,790,522 trainable parameters with ViT-L/14. The same model at every scale.
defaults: [{/schema/policy@_here_: base}, _self_]
name: base
n_layers: 4
n_heads: 8
mlp_dim: 512
