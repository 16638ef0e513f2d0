# @package _global_
# CPU scale: the embedded encoder family and budgets that fit 2 cores.
defaults:
  - override /encoder: emb_small
  - override /train: cpu
  - override /eval: cpu
