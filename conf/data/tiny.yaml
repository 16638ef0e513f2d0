defaults: [base_data, _self_]
name: tiny
mixture:
  - {suite: pnp_train, episodes: 4}
