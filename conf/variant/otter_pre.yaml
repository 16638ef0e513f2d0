# @package _global_
# Table row: OTTER-OXE analog: pretrained on the pretraining mixture, then finetuned on the task data.
defaults:
  - override /ablation: otter
  - override /data@pretrain_data: pretrain
variant: otter_pre
