# Encoder scaling (paper Figure 5) at CPU scale: the embedded encoder family of rising FLOPs.
#   python -m otter_exp --config-dir sweeps --config-name encoder_scaling --multirun
# Curve: python -m analysis.scaling runs/sweeps/encoder_scaling
defaults:
  - config
  - _self_

out_root: runs/sweeps/encoder_scaling
hydra:
  searchpath: [file://conf]
  sweeper:
    params:
      +variant: otter
      encoder: emb_tiny,emb_small,emb_base
      seed: 0,1,2
