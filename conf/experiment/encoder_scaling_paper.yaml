# @package _global_
# Encoder scaling (paper Figure 5) at paper scale: CLIP ViT-B/32, B/16 and L/14 with the paper's budget.
#   python -m otter_exp -m +experiment=encoder_scaling_paper hydra/launcher=slurm
defaults:
  - override /scale: paper

out_root: runs/sweeps/encoder_scaling_paper
hydra:
  sweeper:
    params:
      variant: otter
      encoder: vitb32,vitb16,vitl14
      seed: 0,1,2
