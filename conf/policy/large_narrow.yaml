# The CPU-scale OTTER-L: the large policy's 8 layers and 768 MLP with base_narrow's pooled widths, so
# that it differs from base_narrow in depth and MLP only, as OTTER-L differs from OTTER in the paper.
defaults: [large, _self_]
name: large_narrow
vision_pool_width: 32
text_pool_width: 16
proprio_width: 32
pool_mlp: 128
