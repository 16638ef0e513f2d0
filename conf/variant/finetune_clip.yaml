# @package _global_
# Table row: OTTER (Finetune CLIP)
defaults:
  - override /ablation: finetune_clip
variant: finetune_clip
