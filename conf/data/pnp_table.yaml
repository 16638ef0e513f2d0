# The pick-and-place data of the CPU-scale tables: the `pnp` option with the 200 demos they were measured
# at (the main job's default is 400 since 2026-12-20). Named `pnp` like it: same suite, same recording.
defaults: [pnp, _self_]
mixture:
  - {suite: pnp_train, episodes: 200}
