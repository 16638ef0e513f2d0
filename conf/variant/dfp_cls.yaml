# @package _global_
# Table row: DFP-OTTER (CLS)
defaults:
  - override /ablation: dfp_cls
variant: dfp_cls
