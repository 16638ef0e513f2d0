# @package _global_
# Table row: OTTER (xattn)
defaults:
  - override /ablation: xattn
variant: xattn
