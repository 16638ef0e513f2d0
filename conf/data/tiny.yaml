defaults: [{/schema/data@_here_: base}, _self_]
name: tiny
mixture:
  - {suite: pnp_train, episodes: 4}
