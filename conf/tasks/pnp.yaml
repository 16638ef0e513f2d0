# Single primitive: 10 in-distribution and 7 unseen pick-and-place tasks.
defaults: [{/schema/tasks@_here_: base}, _self_]
name: pnp
train_suites: [pnp_train]
unseen_suites: [pnp_unseen]
max_steps: 120  # 10 Hz; the scripted expert needs 35 steps on average, 52 at most (150 episodes)
