# @package _global_
# Table row: DFP-OTTER
defaults:
  - override /ablation: dfp
variant: dfp
