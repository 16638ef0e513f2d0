defaults: [{/schema/ablation@_here_: base}, _self_]
name: oracle_state
# privileged object and container state (envs/state.py) instead of image features, through the same
# transformer and head; f'_l and f_e as OTTER has them. pnp suites only.
step_input: oracle_state
