# @package _global_
# CPU scale (the default): budgets and context only. The embedded encoder family, budgets that fit 2
# cores, and the paper's simulation context (T=4) instead of its real-robot one (T=12), which costs ~3x
# more per step on a CPU; the horizon stays H=12. The policy's widths, layers and MLPs are the policy
# option's own (the root default is `policy=base_narrow`; `policy=base` is the paper's model here too).
defaults:
  - override /encoder: emb_small_conv  # the default encoder since 2026-12-21 (conf/encoder/emb_small_conv.yaml)
  - override /train: cpu
  - override /eval: cpu
policy:
  context: 4
