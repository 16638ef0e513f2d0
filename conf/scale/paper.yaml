# @package _global_
# Paper scale: real CLIP (ViT-L/14 unless a sweep says otherwise), the paper's budgets, 224 px,
# context T=12 and horizon H=12 (the real-robot setting of the paper's Table 4).
defaults:
  - override /encoder: vitl14
  - override /train: paper
  - override /eval: paper
policy:
  context: 12
