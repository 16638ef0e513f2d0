# @package _global_
# Table row: OTTER. The policy is the scale's: base_narrow at CPU scale (the root default), the paper's
# base under scale=paper.
defaults:
  - override /ablation: otter
variant: otter
