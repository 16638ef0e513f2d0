#!/usr/bin/env bash
# Encoder scaling (paper Figure 5) at paper scale: CLIP ViT-B/32, B/16 and L/14 with the paper's budget.
# Runs every grid point of conf/experiment/encoder_scaling_paper.yaml, then analysis.scaling on the runs.
# Runs land in runs/sweeps/encoder_scaling_paper under the working directory (or out_root=DIR); finished runs
# are reused. Extra arguments narrow or change the grid: 'variant=otter,dfp' seed=0 hydra/launcher=local
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/resuming.bash"
out=runs/sweeps/encoder_scaling_paper
for a in "$@"; do case $a in out_root=*) out=${a#out_root=} ;; esac; done
resuming python -m otter_exp -m +experiment=encoder_scaling_paper "$@"
python -m analysis.scaling "$out"
