# Smoke tests: a few pick-and-place demos. The demo time limit stays above the expert's ~25-40 steps
# even when tasks=tiny shortens evaluation episodes.
defaults: [{/schema/data@_here_: base}, _self_]
name: tiny
mixture:
  - {suite: pnp_train, episodes: 4}
max_steps: 80
