# A few steps: tests and smoke runs.
defaults: [{/schema/train@_here_: base}, _self_]
name: tiny
steps: 6
batch_size: 8
warmup_steps: 2
cache_views: 1
log_every: 2
ckpt_every: 3
