"""The bottom layer: what every stage needs and nothing stage-specific.

Run directories and their status, locks, free-space checks, app files read with clear errors, content
hashes, device and precision, torch.distributed plumbing, checkpoint IO, SIGTERM handling and logging.
Modules here import nothing of otter_exp but each other and ``otter_exp.config`` (which imports no
otter_exp module), so that envs, data, models, training and evaluation all build on them.
"""
