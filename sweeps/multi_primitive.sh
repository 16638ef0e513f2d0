#!/usr/bin/env bash
# Multi-primitive table (paper Table 2): all four primitives, evaluated on their unseen suites.
# Runs every grid point of conf/experiment/multi_primitive.yaml, then analysis.tables on the runs.
# Runs land in runs/sweeps/multi_primitive under the working directory (or out_root=DIR); finished runs
# are reused. Extra arguments narrow or change the grid: 'variant=otter,dfp' seed=0 hydra/launcher=local
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/resuming.bash"
out=runs/sweeps/multi_primitive
for a in "$@"; do case $a in out_root=*) out=${a#out_root=} ;; esac; done
resuming python -m otter_exp -m +experiment=multi_primitive "$@"
python -m analysis.tables "$out"
