# The paper's protocol: 10 trials per task.
defaults: [{/schema/eval@_here_: base}, _self_]
name: paper
episodes_per_task: 10
num_envs: 8
videos_per_task: 2
