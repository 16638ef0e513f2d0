# @package _global_
# Table row: oracle state (the privileged object and container state instead of images; pnp only)
defaults:
  - override /ablation: oracle_state
variant: oracle_state
