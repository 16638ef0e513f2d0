# @package _global_
# Table row: OTTER-OXE-L analog, the paper's large policy. At CPU scale the row is otter_l_pre_narrow.
defaults:
  - override /ablation: none
  - override /policy: large
train:
  pretrain_data: pretrain
variant: otter_l_pre
