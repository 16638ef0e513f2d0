# submitit's local executor: the SLURM code path on one machine (used by the tests).
defaults: [submitit_local]
timeout_min: 60
