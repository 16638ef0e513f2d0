# Root config: python -m otter_exp [group=option ...] [key=value ...]
defaults:
  - otter_schema
  - encoder: emb_small_conv  # conv stem + shape asked for hard (docs/encoder.md); emb_small: the linear patch
  - policy: base_narrow  # the CPU-scale OTTER; policy=base / large: the paper's models
  - ablation: otter  # the full model; conf/ablation: what each row removes or swaps
  - data: pnp
  - tasks: pnp
  - train: cpu
  - eval: cpu
  - data@pretrain_data: null  # OTTER-Pre's pretraining mixture: a data option (variant=otter_pre: pretrain)
  - scale: cpu  # budgets and context; scale=paper: ViT-L/14, policy=base, the paper's budgets, T=12
  - variant: null  # a table row: sets the components above (conf/variant); sweeps pick rows with it
  - _self_
  - override hydra/job_logging: stdout

stage: all
seed: 0
device: auto
precision: fp32
workers: 0  # cores for collection, cache and training; 0: auto (OMP_NUM_THREADS if set, else all)
out_root: runs
out_dir: null
data_root: data_cache

hydra:
  # The app picks its own run directory from the config hash (see otter_exp/runtime/rundir.py), so that
  # rerunning a command resumes it. Hydra itself writes nothing next to the run.
  output_subdir: null
  run:
    dir: .
  sweep:
    dir: ${out_root}/multirun
    subdir: ${hydra.job.num}
  job:
    chdir: false
