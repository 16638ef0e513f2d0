# Multi-primitive: the four primitives, train and unseen.
defaults: [{/schema/tasks@_here_: base}, _self_]
name: all
train_suites: [pnp_train, poke_train, pour_train, drawer_train]
unseen_suites: [pnp_unseen, poke_unseen, pour_unseen, drawer_unseen]
max_steps: 100  # 10 Hz; the slowest expert (pour) needs 56 steps on average, 77 at most (150 episodes)
