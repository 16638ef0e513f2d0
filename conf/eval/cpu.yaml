# CPU-sized evaluation: 2 episodes per task (10 train + 7 unseen pick-and-place tasks = 34 episodes),
# 8 envs batched in one SerialEnv (the renderer already keeps both cores busy).
defaults: [{/schema/eval@_here_: base}, _self_]
name: cpu
episodes_per_task: 2
num_envs: 8
videos_per_task: 1
