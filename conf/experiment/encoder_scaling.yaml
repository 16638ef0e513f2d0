# @package _global_
# Encoder scaling (paper Figure 5) at CPU scale: the embedded encoder family of rising FLOPs.
#   python -m otter_exp -m +experiment=encoder_scaling
# Curve: python -m analysis.scaling runs/sweeps/encoder_scaling
defaults:
  - override /scale: cpu_table  # the tables' budget: 1500 steps (conf/scale/cpu_table.yaml)
# and the 200 pick-and-place demos they were measured at (the main job's default is 400 since
# 2026-12-20) with DART 0.02 (the default's is 0.04 since 2026-12-21); post-success frames and cameras
# stay the data option's own.
data:
  mixture:
    - {suite: pnp_train, episodes: 200}
  dart_noise: 0.02

out_root: runs/sweeps/encoder_scaling
hydra:
  sweeper:
    params:
      variant: otter
      encoder: emb_tiny,emb_small,emb_base
      seed: 0,1,2
