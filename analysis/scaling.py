"""The CLIP-FLOPs scaling curve (paper Figure 5): success against inference GFLOPs per image.

    python -m analysis.scaling runs/sweeps/encoder_scaling [--metric score|success] [--out DIR]

One line per split (train, unseen), log-x, error bars = standard error over trials and seeds.
Writes ``scaling.png``, ``scaling.pdf`` and ``scaling.csv``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from analysis.plots import save_figure  # noqa: E402
from analysis.runs import EVAL_HELP, SCALING_KEYS, check_comparable, load_runs  # noqa: E402
from analysis.stats import aggregate  # noqa: E402


def run_gflops(run_dir: str, cfg: dict, eval_dir: str | None = None) -> float:
    """GFLOPs per image as the run recorded it (its evaluation's results.json, or the run's own in runs
    of the old layout), else computed from the encoder config."""
    results = Path(eval_dir) / "results.json" if eval_dir else Path(run_dir) / "results.json"
    if not results.exists():
        results = Path(run_dir) / "results.json"
    if results.exists():
        value = json.loads(results.read_text()).get("gflops_per_image")
        if value:
            return float(value)
    from omegaconf import OmegaConf

    from otter_exp.models.flops import image_gflops

    return float(image_gflops(OmegaConf.create(cfg["encoder"])))


def scaling_frame(root: str | Path, metric: str = "score", evaluation: str | None = None) -> pd.DataFrame:
    runs = load_runs(root, evaluation)
    done = runs.runs[runs.runs["state"] == "done"]
    if done.empty:
        raise ValueError(f"no finished runs under {root}")
    check_comparable(done, SCALING_KEYS)
    gflops = {r: run_gflops(r, runs.configs[r], e) for r, e in zip(done["run_dir"], done["eval_dir"])}
    eps = runs.episodes.assign(gflops=runs.episodes["run_dir"].map(gflops))
    return aggregate(eps, ["encoder.name", "gflops", "split"], metric).sort_values("gflops")


def plot(frame: pd.DataFrame, out: Path, metric: str) -> None:
    fig, ax = plt.subplots(figsize=(4.5, 3.4))
    for split, g in frame.groupby("split"):
        ax.errorbar(
            g["gflops"],
            100 * g["mean"],
            yerr=100 * g["stderr"].fillna(0),
            marker="o",
            capsize=3,
            label=f"{split} tasks",
        )
        for _, r in g.iterrows():
            ax.annotate(
                r["encoder.name"],
                (r["gflops"], 100 * r["mean"]),
                fontsize=7,
                xytext=(3, 3),
                textcoords="offset points",
            )
    ax.set_xscale("log")
    ax.set_xlabel("encoder inference GFLOPs per image (log)")
    ax.set_ylabel(f"{metric} (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    save_figure(fig, out, "scaling")


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root")
    ap.add_argument("--metric", default="score", choices=["score", "success"])
    ap.add_argument("--eval", default=None, help=EVAL_HELP)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    out = Path(args.out) if args.out else Path(args.root) / "analysis"
    out.mkdir(parents=True, exist_ok=True)
    frame = scaling_frame(args.root, args.metric, args.eval)
    frame.to_csv(out / "scaling.csv", index=False)
    plot(frame, out, args.metric)
    print(frame.to_string(index=False))
    return out


if __name__ == "__main__":
    main()
