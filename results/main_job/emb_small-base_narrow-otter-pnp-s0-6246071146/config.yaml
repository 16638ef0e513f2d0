encoder:
  name: emb_small
  kind: embedded
  model: otter-emb-small
  pretrained: shipped
  cache_dir: null
  readout: attn
  image_size: 96
  text_tokens: 15
  feature_dim: 96
policy:
  name: base_narrow
  n_layers: 4
  n_heads: 8
  mlp_dim: 512
  dropout: 0.0
  context: 4
  horizon: 12
  pool_readouts: 4
  pool_heads: 8
  pool_blocks: 2
  pool_mlp: 128
  vision_pool_width: 32
  text_pool_width: 16
  proprio_width: 32
  pos_embed: 2d
  pos_base: 10000.0
  pos_scale: 1.0
  time_embed: absolute
  tau_init: 0.07
  exec_horizon: 8
  ensemble: exp
  ensemble_k: 0.01
ablation:
  name: otter
  fusion: otter
  use_fe: true
  use_fl: true
  vision: clip
  finetune_encoder: false
  step_input: vision
data:
  name: pnp
  path: null
  mixture:
  - suite: pnp_train
    episodes: 200
  seed: 0
  cameras:
  - primary
  - wrist
  include_unseen: false
  embodiment: default
  max_steps: null
  distractors: null
  post_success_steps: 10
  dart_noise: 0.02
tasks:
  name: pnp
  train_suites:
  - pnp_train
  unseen_suites:
  - pnp_unseen
  max_steps: 120
  distractors:
  - 2
  - 3
  control_hz: 10.0
train:
  name: cpu
  steps: 1500
  batch_size: 64
  lr: 0.001
  warmup_steps: 100
  weight_decay: 0.01
  grad_clip: 1.0
  cache_views: 1
  augment: false
  crop_ratio:
  - 0.9
  - 1.1
  crop_scale:
  - 0.8
  - 1.0
  brightness: 0.2
  contrast:
  - 0.8
  - 1.2
  saturation:
  - 0.8
  - 1.2
  hue: 0.1
  log_every: 50
  ckpt_every: 500
  chunk_pad: pad
  pretrain_steps: null
  pretrain_episodes: 200
  init_from: null
eval:
  name: cpu
  episodes_per_task: 2
  num_envs: 8
  videos_per_task: 1
  video_format: gif
pretrain_data: null
variant: null
stage: all
seed: 0
device: auto
precision: fp32
out_root: runs
out_dir: null
data_root: data_cache
