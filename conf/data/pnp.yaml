# DS-PnP analog: pick-and-place demos on the 10 robot-seen tasks.
defaults: [{/schema/data@_here_: base}, _self_]
name: pnp
mixture:
  - {suite: pnp_train, episodes: 200}
