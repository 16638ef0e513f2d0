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
# 3000 steps since 2026-12-21 (results/multi_primitive_3000): the four primitives share one policy's budget,
# and at the tables' 1500 steps pick-and-place fell from 52% (single primitive) to 27% and pour was barely
# learned; at 3000, OTTER seed 0 rose from 22.8% / 24.1% to 45.6% / 29.6% (train / unseen).
train:
  steps: 3000
