# @package _global_
# Table row: OTTER w.o. CLIP vision
defaults:
  - override /ablation: no_clip_vision
variant: no_clip_vision
