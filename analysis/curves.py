"""Training curves from each run's metrics.csv, one line per run, grouped by table row.

python -m analysis.curves runs/sweeps/single_primitive [--key loss] [--out DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from analysis.plots import save_figure  # noqa: E402
from analysis.runs import load_runs  # noqa: E402


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root")
    ap.add_argument("--key", default="loss")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    runs = load_runs(args.root)
    out = Path(args.out) if args.out else Path(args.root) / "analysis"
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(5, 3.4))
    colors = {}
    drawn = 0
    for _, r in runs.runs.iterrows():
        f = Path(r["run_dir"]) / "metrics.csv"
        if not f.exists():
            continue
        m = pd.read_csv(f)
        if args.key not in m.columns or "step" not in m.columns:
            continue
        label = r.get("label", "?")
        first = label not in colors
        color = colors.setdefault(label, f"C{len(colors) % 10}")
        ax.plot(m["step"], m[args.key], color=color, alpha=0.8, lw=1, label=label if first else None)
        drawn += 1
    if not drawn:
        raise ValueError(f"no metrics.csv with columns step and {args.key!r} under {args.root}")
    ax.set_xlabel("step")
    ax.set_ylabel(args.key)
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, out, f"curves_{args.key}")
    print(f"{drawn} curves -> {out}")
    return out


if __name__ == "__main__":
    main()
