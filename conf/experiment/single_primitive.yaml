# @package _global_
# Single-primitive table (paper Table 1): OTTER, its ablations, OTTER-L and OTTER pretrained then finetuned,
# trained on the pick-and-place data, evaluated on the train and unseen pick-and-place suites.
#   python -m otter_exp -m +experiment=single_primitive
# CPU scale: OTTER is base_narrow and OTTER-L large_narrow; the paper-scale table is single_primitive_paper.
# Tables: python -m analysis.tables runs/sweeps/single_primitive
defaults:
  - override /scale: cpu_table  # the tables' budget: 1500 steps (conf/scale/cpu_table.yaml)
# and the 200 pick-and-place demos they were measured at (the main job's default is 400 since
# 2026-12-20) with DART 0.02 (the default's is 0.04 since 2026-12-21); post-success frames and cameras
# stay the data option's own.
data:
  mixture:
    - {suite: pnp_train, episodes: 200}
  dart_noise: 0.02

out_root: runs/sweeps/single_primitive
hydra:
  sweeper:
    params:
      variant: otter,dfp,finetune_clip,no_clip_vision,no_fe,no_fl,otter_l_narrow,otter_pre,oracle_state
      seed: 0,1,2
