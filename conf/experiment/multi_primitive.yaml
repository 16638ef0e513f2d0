# @package _global_
# Multi-primitive table (paper Table 2): all four primitives, evaluated on their unseen suites; DFP beside
# OTTER tests the central claim (text-aware selection) across primitives.
#   python -m otter_exp -m +experiment=multi_primitive
# CPU scale: OTTER-L rows are large_narrow; the paper-scale table is multi_primitive_paper.
defaults:
  - override /scale: cpu_table  # the tables' budget: 1500 steps (conf/scale/cpu_table.yaml)
  - override /data: all
  - override /tasks: all

out_root: runs/sweeps/multi_primitive
hydra:
  sweeper:
    params:
      variant: otter,dfp,otter_l_narrow,otter_pre,otter_l_pre_narrow
      seed: 0,1,2
