# @package _global_
# Paper scale: real CLIP (ViT-L/14 unless a sweep says otherwise), the paper's budgets, 224 px.
defaults:
  - override /encoder: vitl14
  - override /train: paper
  - override /eval: paper
