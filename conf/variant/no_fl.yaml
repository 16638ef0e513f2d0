# @package _global_
# Table row: OTTER w.o. f'_l
defaults:
  - override /ablation: no_fl
variant: no_fl
