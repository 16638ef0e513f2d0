# DS-ALL analog: all four primitives.
defaults: [{/schema/data@_here_: base}, _self_]
name: all
mixture:
  - {suite: pnp_train, episodes: 200}
  - {suite: poke_train, episodes: 80}
  - {suite: pour_train, episodes: 80}
  - {suite: drawer_train, episodes: 80}
