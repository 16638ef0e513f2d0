# @package _global_
# Table row: OTTER-L at CPU scale: large_narrow, which is to base_narrow (the CPU-scale OTTER) what the
# paper's large is to base. Labelled otter_l, so that the CPU-scale tables keep their OTTER-L row.
defaults:
  - override /ablation: otter
  - override /policy: large_narrow
variant: otter_l
