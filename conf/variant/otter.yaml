# @package _global_
# Table row: OTTER
defaults:
  - override /ablation: none
variant: otter
