# @package _global_
# CPU scale (the default): the embedded encoder family, budgets that fit 2 cores, and the paper's
# simulation context (T=4) instead of its real-robot one (T=12), which costs ~3x more per step on a CPU.
# The horizon stays H=12. The pooled widths are halved (step token 352 instead of 704, so the causal
# transformer, which dominates a training step, is 2-4x cheaper): measured here, the narrow base policy
# trains at ~420 samples/s against ~110 and fits its data better within the same minutes (loss 0.09 vs
# 0.15). Layer counts stay the paper's; `scale=paper` restores the widths and Table 4's parameter counts.
defaults:
  - override /encoder: emb_small
  - override /train: cpu
  - override /eval: cpu
policy:
  context: 4
  vision_pool_width: 32  # per readout: 4 x 32 = 128 per camera (paper: 256)
  text_pool_width: 16  # 4 x 16 = 64 (paper: 128)
  proprio_width: 32  # (paper: 64)
  pool_mlp: 128  # (paper: 512)
