# @package _global_
# Encoder scaling (paper Figure 5) at CPU scale: the embedded encoder family of rising FLOPs.
#   python -m otter_exp -m +experiment=encoder_scaling
# Curve: python -m analysis.scaling runs/sweeps/encoder_scaling
defaults:
  - override /scale: cpu_table  # the tables' budget: 1500 steps (conf/scale/cpu_table.yaml)
  - override /data: pnp_table  # and 200 demos (conf/data/pnp_table.yaml)

out_root: runs/sweeps/encoder_scaling
hydra:
  sweeper:
    params:
      variant: otter
      encoder: emb_tiny,emb_small,emb_base
      seed: 0,1,2
