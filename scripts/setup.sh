#!/usr/bin/env bash
# One-command setup on a fresh machine: system libraries for headless MuJoCo rendering, a virtual
# environment in .venv, and the pinned Python packages. Safe to rerun: it skips what is already done.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
VENV=${VENV:-.venv}

# 1. System libraries: Mesa EGL for MUJOCO_GL=egl (the default), OSMesa for MUJOCO_GL=osmesa.
pkgs=(libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libosmesa6)
missing=()
if command -v dpkg >/dev/null 2>&1; then
  for p in "${pkgs[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
fi
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "[setup] installing system packages: ${missing[*]}"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  else
    echo "[setup] missing system packages for headless rendering: ${missing[*]}" >&2
    echo "[setup] install them with: sudo apt-get install ${missing[*]}" >&2
    exit 1
  fi
fi

# 2. Virtual environment and pinned packages (skipped when pyproject.toml is unchanged).
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -c 'import sys; v=sys.version_info; sys.exit(0 if (3,10)<=v[:2]<(3,13) else 1)' || {
    echo "[setup] need Python 3.10-3.12 (3.11 finds the torch wheels on this machine's disk)" >&2; exit 1; }
  echo "[setup] creating $VENV with $("$PY" --version)"
  "$PY" -m venv "$VENV"
fi
stamp="$VENV/.otter-exp-installed"
want=$(sha256sum pyproject.toml | cut -c1-16)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "[setup] installing otter-exp and its pinned dependencies (a few minutes on a fresh machine)"
  start=$(date +%s)
  "$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null 2>&1 || true
  "$VENV/bin/python" -m pip install -q -e ".[dev]" 2>&1 | grep -v "is neither a file nor a directory" || true
  "$VENV/bin/python" -c "import torch, torchvision, torchrl, tensordict, open_clip, mujoco, dm_control, hydra" \
    || { echo "[setup] import check failed" >&2; exit 1; }
  echo "$want" > "$stamp"
  echo "[setup] installed in $(( $(date +%s) - start )) s; venv size $(du -sh "$VENV" | cut -f1)"
else
  echo "[setup] $VENV is up to date"
fi
