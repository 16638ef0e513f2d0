#!/usr/bin/env bash
# Encoder scaling on the conv-stem encoders (emb_tiny_conv, emb_small_conv) at the main job's budget.
# Runs every grid point of conf/experiment/encoder_scaling_conv.yaml, then analysis.scaling on the runs
# (success, the metric results/encoder_scaling_conv reports). Runs land in runs/sweeps/encoder_scaling_conv
# under the working directory (or out_root=DIR); finished runs are reused. Extra arguments narrow or
# change the grid: seed=0 eval.episodes_per_task=8 hydra/launcher=local
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/resuming.bash"
out=runs/sweeps/encoder_scaling_conv
for a in "$@"; do case $a in out_root=*) out=${a#out_root=} ;; esac; done
resuming python -m otter_exp -m +experiment=encoder_scaling_conv "$@"
python -m analysis.scaling "$out" --metric success
