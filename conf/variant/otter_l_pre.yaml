# @package _global_
# Table row: OTTER-OXE-L analog, the paper's large policy. At CPU scale the row is otter_l_pre_narrow.
defaults:
  - override /ablation: otter
  - override /data@pretrain_data: pretrain
  - override /policy: large
variant: otter_l_pre
