# @package _global_
# Table row: OTTER-OXE-L analog at CPU scale (large_narrow; see otter_l_narrow).
defaults:
  - override /ablation: otter
  - override /data@pretrain_data: pretrain
  - override /policy: large_narrow
variant: otter_l_pre
