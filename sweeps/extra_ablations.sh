#!/usr/bin/env bash
# The appendix's two extra ablations (paper Table 6): CLIP's CLS token and learned cross-attention.
# Runs every grid point of conf/experiment/extra_ablations.yaml, then analysis.tables on the runs.
# Runs land in runs/sweeps/extra_ablations under the working directory (or out_root=DIR); finished runs
# are reused. Extra arguments narrow or change the grid: 'variant=otter,dfp' seed=0 hydra/launcher=local
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/resuming.bash"
out=runs/sweeps/extra_ablations
for a in "$@"; do case $a in out_root=*) out=${a#out_root=} ;; esac; done
resuming python -m otter_exp -m +experiment=extra_ablations "$@"
python -m analysis.tables "$out"
