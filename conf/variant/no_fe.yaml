# @package _global_
# Table row: OTTER w.o. f_e
defaults:
  - override /ablation: no_fe
variant: no_fe
