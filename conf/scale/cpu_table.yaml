# @package _global_
# CPU scale for the paper's tables (+experiment=single_primitive, encoder_scaling, multi_primitive): the
# CPU scale with the policy budget the tables were measured at, 1500 steps (the main job's default was
# raised to 3000 on 2026-12-20, with 400 demos instead of 200: conf/train/cpu.yaml). Why pinned: a 3-seed
# sweep of every row has to fit in hours on 2 cores, and the committed tables (results/) are what the
# experiments' commands reproduce (float32 feature caches, as they were measured: the main job's bf16
# cache came on 2026-12-21), and on `encoder=emb_small`, the linear-patch encoder that was the default until
# 2026-12-21 (the main job's is emb_small_conv since). `scale=cpu` or `scale=paper` on the command line replaces it.
defaults:
  - cpu
  - override /encoder: emb_small  # the encoder the committed tables were measured with
  - _self_
train:
  steps: 1500
  cache_precision: null
