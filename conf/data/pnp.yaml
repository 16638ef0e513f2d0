# DS-PnP analog: pick-and-place demos on the 10 robot-seen tasks.
defaults: [base_data, _self_]
name: pnp
mixture:
  - {suite: pnp_train, episodes: 200}
