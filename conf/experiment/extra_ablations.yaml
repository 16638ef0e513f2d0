# @package _global_
# The appendix's two extra ablations (paper Table 6): CLIP's CLS token and learned cross-attention.
#   python -m otter_exp -m +experiment=extra_ablations [scale=paper]
# No row changes the policy size, so one file serves both scales (base_narrow at CPU scale, base at paper).
out_root: runs/sweeps/extra_ablations
hydra:
  sweeper:
    params:
      variant: otter,dfp_cls,xattn
      seed: 0,1,2
