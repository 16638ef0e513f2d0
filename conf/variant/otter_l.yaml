# @package _global_
# Table row: OTTER-L
defaults:
  - override /ablation: none
  - override /policy: large
variant: otter_l
