# @package _global_
# Single-primitive table (paper Table 1) at paper scale: ViT-L/14, the paper's budgets, T=12, and the
# paper's policies (OTTER = base, OTTER-L = large).
#   python -m otter_exp -m +experiment=single_primitive_paper hydra/launcher=slurm
# Tables: python -m analysis.tables runs/sweeps/single_primitive_paper
defaults:
  - override /scale: paper

out_root: runs/sweeps/single_primitive_paper
hydra:
  sweeper:
    params:
      variant: otter,dfp,finetune_clip,no_clip_vision,no_fe,no_fl,otter_l,otter_pre,oracle_state
      seed: 0,1,2
