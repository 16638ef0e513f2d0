# The paper's budget (Table 5): 40k steps, warmup 2000, batch 64.
defaults: [{/schema/train@_here_: base}, _self_]
name: paper
steps: 40000
batch_size: 64
warmup_steps: 2000
cache_views: 8
log_every: 100
ckpt_every: 2000
