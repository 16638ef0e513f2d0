# @package _global_
# Table row: OTTER-L, the paper's large policy (Table 4). At CPU scale the row is otter_l_narrow.
defaults:
  - override /ablation: otter
  - override /policy: large
variant: otter_l
