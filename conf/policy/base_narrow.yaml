# The CPU-scale OTTER (the root default): the base policy's layers, heads and MLP with halved pooled
# widths (step token 352 instead of 704, so the causal transformer, which dominates a training step, is
# 2-4x cheaper). Measured on 2 cores: ~420 samples/s against ~110, and a lower loss within the same
# minutes (0.09 vs 0.15; docs/architecture.md, "CPU scale"). `policy=base` is the paper's model.
defaults: [base, _self_]
name: base_narrow
vision_pool_width: 32  # per readout: 4 x 32 = 128 per camera (base: 256)
text_pool_width: 16  # 4 x 16 = 64 (base: 128)
proprio_width: 32  # (base: 64)
pool_mlp: 128  # (base: 512)
