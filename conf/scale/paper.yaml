# @package _global_
# Paper scale: budgets and context only. Real CLIP (ViT-L/14 unless the command line or a sweep names
# another), the paper's budgets, 224 px, context T=12 and horizon H=12 (the real-robot setting of the
# paper's Table 4). It selects the paper's `policy=base` in place of the CPU default base_narrow; a
# `policy=...` on the command line still wins, and no policy option is changed.
defaults:
  - override /encoder: vitl14
  - override /policy: base
  - override /train: paper
  - override /eval: paper
policy:
  context: 12
