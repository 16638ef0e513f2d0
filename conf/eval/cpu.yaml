defaults: [{/schema/eval@_here_: base}, _self_]
name: cpu
episodes_per_task: 4
num_envs: 8
videos_per_task: 1
