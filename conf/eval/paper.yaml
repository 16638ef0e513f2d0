# The paper's protocol: 10 trials per task.
defaults: [base_eval, _self_]
name: paper
episodes_per_task: 10
num_envs: 8
videos_per_task: 2
