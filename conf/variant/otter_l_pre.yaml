# @package _global_
# Table row: OTTER-OXE-L analog.
defaults:
  - override /ablation: none
  - override /policy: large
train:
  pretrain_data: pretrain
variant: otter_l_pre
