# SLURM through submitit: python -m otter_exp --multirun hydra/launcher=slurm ...
defaults: [submitit_slurm]
timeout_min: 720
gpus_per_node: 1
tasks_per_node: 1
cpus_per_task: 8
mem_gb: 64
