defaults: [{/schema/tasks@_here_: base}, _self_]
name: tiny
train_suites: [pnp_train]
unseen_suites: [pnp_unseen]
max_steps: 20
