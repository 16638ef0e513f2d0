defaults: [{/schema/eval@_here_: base}, _self_]
name: tiny
episodes_per_task: 1
num_envs: 2
videos_per_task: 0
