# @package _global_
# Single-primitive table (paper Table 1): OTTER, its ablations, OTTER-L and OTTER pretrained then finetuned,
# trained on the pick-and-place data, evaluated on the train and unseen pick-and-place suites.
#   python -m otter_exp -m +experiment=single_primitive
# CPU scale: OTTER is base_narrow and OTTER-L large_narrow; the paper-scale table is single_primitive_paper.
# Tables: python -m analysis.tables runs/sweeps/single_primitive
defaults:
  - override /scale: cpu_table  # the tables' budget: 1500 steps (conf/scale/cpu_table.yaml)
  - override /data: pnp_table  # and 200 demos (conf/data/pnp_table.yaml)

out_root: runs/sweeps/single_primitive
hydra:
  sweeper:
    params:
      variant: otter,dfp,finetune_clip,no_clip_vision,no_fe,no_fl,otter_l_narrow,otter_pre,oracle_state
      seed: 0,1,2
