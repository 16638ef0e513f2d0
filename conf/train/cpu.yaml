# CPU-sized budget for the default run (2 cores, minutes).
defaults: [{/schema/train@_here_: base}, _self_]
name: cpu
steps: 1500
batch_size: 64
warmup_steps: 100
cache_views: 2
log_every: 50
ckpt_every: 250
