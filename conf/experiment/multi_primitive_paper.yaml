# @package _global_
# Multi-primitive table (paper Table 2) at paper scale, with the paper's base and large policies.
#   python -m otter_exp -m +experiment=multi_primitive_paper hydra/launcher=slurm
defaults:
  - override /data: all
  - override /tasks: all
  - override /scale: paper

out_root: runs/sweeps/multi_primitive_paper
hydra:
  sweeper:
    params:
      variant: otter,dfp,otter_l,otter_pre,otter_l_pre
      seed: 0,1,2
