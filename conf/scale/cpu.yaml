# @package _global_
# CPU scale (the default): the embedded encoder family, budgets that fit 2 cores, and the paper's
# simulation context (T=4) instead of its real-robot one (T=12), which costs ~3x more per step on a CPU.
# The horizon stays H=12, so parameter counts are the paper's.
defaults:
  - override /encoder: emb_small
  - override /train: cpu
  - override /eval: cpu
policy:
  context: 4
