# @package _global_
# Table row: OTTER-OXE-L analog at CPU scale (large_narrow; see otter_l_narrow).
defaults:
  - override /ablation: none
  - override /policy: large_narrow
train:
  pretrain_data: pretrain
variant: otter_l_pre
