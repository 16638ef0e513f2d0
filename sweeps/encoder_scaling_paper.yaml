# Encoder scaling (paper Figure 5) at paper scale: CLIP ViT-B/32, B/16 and L/14 with the paper's budget.
#   python -m otter_exp --config-dir sweeps --config-name encoder_scaling_paper --multirun hydra/launcher=slurm
defaults:
  - config
  - override scale: paper
  - _self_

out_root: runs/sweeps/encoder_scaling_paper
hydra:
  searchpath: [file://conf]
  sweeper:
    params:
      +variant: otter
      encoder: vitb32,vitb16,vitl14
      seed: 0,1,2
