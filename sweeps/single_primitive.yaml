# Single-primitive table (paper Table 1): OTTER, its ablations, OTTER-L and OTTER pretrained then finetuned,
# trained on the pick-and-place data, evaluated on the train and unseen pick-and-place suites.
#   python -m otter_exp --config-dir sweeps --config-name single_primitive --multirun
# CPU scale: OTTER is base_narrow and OTTER-L large_narrow; the paper-scale table is single_primitive_paper.
# Tables: python -m analysis.tables runs/sweeps/single_primitive
defaults:
  - config
  - _self_

out_root: runs/sweeps/single_primitive
hydra:
  searchpath: [file://conf]
  sweeper:
    params:
      +variant: otter,dfp,finetune_clip,no_clip_vision,no_fe,no_fl,otter_l_narrow,otter_pre
      seed: 0,1,2
