"""Paper-style tables from a sweep's runs: mean ± standard error over trials and seeds.

    python -m analysis.tables runs/sweeps/single_primitive [--columns split|suite] [--metric score|success]

Writes ``table.md`` and ``table.tex`` (and ``runs.csv``, the per-run status) into ``<root>/analysis`` or
``--out``. ``table.md`` also holds, per row, why its episodes ended (``failure_table``: the share of
each end reason, the share that lifted the target and the mean xy distance of the first grasp to the
target), so a reader sees why a row fails; ``failures.csv`` holds the same numbers. Runs that failed
or never finished are listed under the table with their reasons; they are never averaged away. Runs
of different configurations (outside the row keys) are refused.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from analysis.runs import EVAL_HELP, ROW_KEYS, SCALING_KEYS, Runs, check_comparable, load_runs
from analysis.stats import aggregate, fmt_pct
from otter_exp.evaluation.metrics import REASONS, failure_stats, reason_column

# Paper names of the table rows (sweep variants).
ROW_NAMES = {
    "otter": "OTTER",
    "dfp": "DFP-OTTER",
    "finetune_clip": "OTTER (Finetune CLIP)",
    "no_clip_vision": "OTTER w.o. CLIP vision",
    "no_fe": "OTTER w.o. $f_e$",
    "no_fl": "OTTER w.o. $f'_l$",
    "otter_l": "OTTER-L",
    "otter_pre": "OTTER-Pre (OXE analog)",
    "otter_l_pre": "OTTER-Pre-L",
    "dfp_cls": "DFP-OTTER (CLS)",
    "xattn": "OTTER (xattn)",
    "oracle_state": "Oracle state (upper bound)",
}


def build_table(runs: Runs, columns: str = "split", metric: str = "score") -> pd.DataFrame:
    eps = runs.episodes
    if eps.empty:
        raise ValueError("no finished run has evaluated episodes")
    if columns not in eps.columns:
        raise ValueError(f"episodes have no column {columns!r}; have {sorted(eps.columns)}")
    cells = aggregate(eps, ["label", columns], metric)
    overall = aggregate(eps, ["label"], metric).assign(**{columns: "mean"})
    cells = pd.concat([cells, overall], ignore_index=True)
    seeds = eps.groupby("label")["seed"].nunique().rename("seeds")
    trials = eps.groupby("label").size().rename("trials")
    table = cells.pivot(index="label", columns=columns, values=["mean", "stderr"])
    out = pd.DataFrame(index=table.index)
    order = [c for c in sorted(cells[columns].unique()) if c != "mean"] + ["mean"]
    for col in order:
        out[col] = [fmt_pct(m, s) for m, s in zip(table["mean"][col], table["stderr"][col])]
    out = out.join(seeds).join(trials)
    out = out.loc[_order(out.index)]
    out.index = [ROW_NAMES.get(k, k) for k in out.index]
    out.index.name = "method"
    return out


def _order(index) -> list:
    rank = {k: i for i, k in enumerate(ROW_NAMES)}
    return sorted(index, key=lambda k: (rank.get(k, 99), k))


def failure_table(runs: Runs) -> pd.DataFrame:
    """Per row: episodes, the share of each end reason that occurs, the lifted share and the mean
    first-grasp xy distance (cm); "-" where the runs recorded no reasons (older evaluations)."""
    eps = runs.episodes
    rows = {label: failure_stats(g) | {"episodes": len(g)} for label, g in eps.groupby("label", sort=True)}
    seen = [r for r in REASONS if any(v[reason_column(r)] > 0 for v in rows.values())]
    out = pd.DataFrame(index=_order(rows))
    out["episodes"] = [rows[k]["episodes"] for k in out.index]
    pct = lambda x: "-" if pd.isna(x) else f"{100 * x:.0f}%"
    for r in seen:
        out[r] = [pct(rows[k][reason_column(r)]) for k in out.index]
    out["lifted"] = [pct(rows[k]["lifted_mean"]) for k in out.index]
    cm = lambda x: "-" if pd.isna(x) else f"{100 * x:.1f}"
    out["first grasp xy (cm)"] = [cm(rows[k]["grasp_xy_mean"]) for k in out.index]
    out.index = [ROW_NAMES.get(k, k) for k in out.index]
    out.index.name = "method"
    return out


def failures(runs: Runs) -> pd.DataFrame:
    df = runs.runs
    bad = df[df["state"] != "done"]
    return bad[["run_dir", "label", "state", "error"]] if not bad.empty else bad


def _md_rows(table: pd.DataFrame) -> list[str]:
    cols = [table.index.name, *table.columns]
    lines = ["| " + " | ".join(map(str, cols)) + " |", "|" + "---|" * len(cols)]
    for name, row in table.iterrows():
        lines.append("| " + " | ".join([str(name), *map(str, row.values)]) + " |")
    return lines


def to_markdown(table: pd.DataFrame, failed: pd.DataFrame, title: str,
                reasons: pd.DataFrame | None = None) -> str:
    lines = [f"### {title}", "", *_md_rows(table)]
    if reasons is not None and not reasons.empty:
        lines += ["", "Why episodes ended (share of episodes; first grasp: mean xy distance of the gripper "
                  "to the target when it first closed):", "", *_md_rows(reasons)]
    if not failed.empty:
        lines += ["", f"**{len(failed)} run(s) not counted** (failed or unfinished):", ""]
        for _, r in failed.iterrows():
            lines.append(f"- `{r['run_dir']}` ({r['label']}): {r['state']}: {r['error']}")
    return "\n".join(lines) + "\n"


def to_latex(table: pd.DataFrame, caption: str) -> str:
    cols = list(table.columns)
    esc = lambda s: str(s).replace("%", r"\%").replace("±", r"$\pm$")
    lines = [
        r"\begin{table}[t]",
        r"\centering",
        r"\begin{tabular}{l|" + "c" * len(cols) + "}",
        r"\toprule",
        "Method & " + " & ".join(esc(c) for c in cols) + r" \\",
        r"\midrule",
    ]
    for name, row in table.iterrows():
        lines.append(str(name) + " & " + " & ".join(esc(v) for v in row.values) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", rf"\caption{{{esc(caption)}}}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root", help="a sweep's out_root (folder of runs)")
    ap.add_argument("--columns", default="split", help="episode column for the table's columns")
    ap.add_argument("--metric", default="score", choices=["score", "success"])
    ap.add_argument("--scaling", action="store_true", help="allow encoders to differ between rows")
    ap.add_argument("--eval", default=None, help=EVAL_HELP)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    runs = load_runs(args.root, args.eval)
    done = runs.runs[runs.runs["state"] == "done"]
    check_comparable(done if not done.empty else runs.runs, SCALING_KEYS if args.scaling else ROW_KEYS)
    if args.scaling:  # one row per encoder
        for df in (runs.runs, runs.episodes):
            if not df.empty:
                df["label"] = df["label"].astype(str) + " / " + df["encoder.name"].astype(str)
    table = build_table(runs, args.columns, args.metric)
    reasons = failure_table(runs)
    failed = failures(runs)
    out = Path(args.out) if args.out else Path(args.root) / "analysis"
    out.mkdir(parents=True, exist_ok=True)
    title = f"{Path(args.root).name}: {args.metric} (mean ± s.e. over trials and seeds)"
    (out / "table.md").write_text(to_markdown(table, failed, title, reasons))
    reasons.to_csv(out / "failures.csv")
    (out / "table.tex").write_text(to_latex(table, title))
    runs.runs[["run_dir", "label", "state", "error"]].to_csv(out / "runs.csv", index=False)
    print(to_markdown(table, failed, title, reasons))
    return out


if __name__ == "__main__":
    main()
