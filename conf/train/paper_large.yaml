# The paper's pretraining / large budget: 60k steps.
defaults: [{/schema/train@_here_: base}, _self_]
name: paper_large
steps: 60000
batch_size: 64
warmup_steps: 2000
cache_views: 8
log_every: 100
ckpt_every: 2000
