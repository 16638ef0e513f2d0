# Multi-primitive table (paper Table 2) at paper scale, with the paper's base and large policies.
#   python -m otter_exp --config-dir sweeps --config-name multi_primitive_paper --multirun hydra/launcher=slurm
defaults:
  - config
  - override data: all
  - override tasks: all
  - override scale: paper
  - _self_

out_root: runs/sweeps/multi_primitive_paper
hydra:
  searchpath: [file://conf]
  sweeper:
    params:
      +variant: otter,otter_l,otter_pre,otter_l_pre
      seed: 0,1,2
