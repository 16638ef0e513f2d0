# CPU-sized budget for the default run (2 shared cores). Measured on this machine under load, with
# policy.context=4 policy.horizon=4 and precision=bf16: ~0.5 s per step at batch 64, so 800 steps take
# ~7 min; collection (~2.5-3 min), the emb cache and evaluation share the rest of the 15 minutes.
# With the base policy's T=12, H=12 a step costs ~3x more. See the app's report for success rates.
defaults: [{/schema/train@_here_: base}, _self_]
name: cpu
steps: 800
batch_size: 64
warmup_steps: 100
cache_views: 2
log_every: 50
ckpt_every: 200
pretrain_episodes: 200  # OTTER-Pre: 200 demos of the 1000-demo pretraining mixture at CPU scale
