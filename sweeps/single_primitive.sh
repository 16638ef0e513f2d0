#!/usr/bin/env bash
# Single-primitive table (paper Table 1): OTTER, its ablations, OTTER-L and OTTER pretrained then finetuned,
# Runs every grid point of conf/experiment/single_primitive.yaml, then analysis.tables on the runs.
# Runs land in runs/sweeps/single_primitive under the working directory (or out_root=DIR); finished runs
# are reused. Extra arguments narrow or change the grid: 'variant=otter,dfp' seed=0 hydra/launcher=local
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/resuming.bash"
out=runs/sweeps/single_primitive
for a in "$@"; do case $a in out_root=*) out=${a#out_root=} ;; esac; done
resuming python -m otter_exp -m +experiment=single_primitive "$@"
python -m analysis.tables "$out"
