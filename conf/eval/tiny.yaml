defaults: [base_eval, _self_]
name: tiny
episodes_per_task: 1
num_envs: 2
videos_per_task: 0
