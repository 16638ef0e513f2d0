defaults: [base_tasks, _self_]
name: tiny
train_suites: [pnp_train]
unseen_suites: [pnp_unseen]
max_steps: 20
