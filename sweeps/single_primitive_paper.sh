#!/usr/bin/env bash
# Single-primitive table (paper Table 1) at paper scale: ViT-L/14, the paper's budgets, T=12, and the
# Runs every grid point of conf/experiment/single_primitive_paper.yaml, then analysis.tables on the runs.
# Runs land in runs/sweeps/single_primitive_paper under the working directory (or out_root=DIR); finished runs
# are reused. Extra arguments narrow or change the grid: 'variant=otter,dfp' seed=0 hydra/launcher=local
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/resuming.bash"
out=runs/sweeps/single_primitive_paper
for a in "$@"; do case $a in out_root=*) out=${a#out_root=} ;; esac; done
resuming python -m otter_exp -m +experiment=single_primitive_paper "$@"
python -m analysis.tables "$out"
