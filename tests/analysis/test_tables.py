"""Tables and curves from run folders laid out as the pipeline writes them."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from analysis import scaling, tables
from analysis.runs import load_runs
from otter_exp.runtime.rundir import prepare_run_dir


def fake_run(compose, root, overrides, success, state="done", gflops=None):
    """A run directory with the files the pipeline writes; success: list per split of 0/1 outcomes."""
    cfg = compose([f"out_root={root}", *overrides])
    run_dir = prepare_run_dir(cfg)
    (run_dir / "status.json").write_text(
        json.dumps({"state": state, "error": None if state == "done" else "boom"})
    )
    if state == "done":
        rows = [
            {
                "task": f"{split}_task{i % 2}",
                "split": split,
                "seed": i,
                "score": s,
                "success": bool(s),
                "length": 50,
                "wall_time": 1.0,
            }
            for split, outcomes in success.items()
            for i, s in enumerate(outcomes)
        ]
        (run_dir / "eval").mkdir()
        pd.DataFrame(rows).to_csv(run_dir / "eval" / "episodes.csv", index=False)
        pd.DataFrame({"step": [1, 2, 3], "loss": [1.0, 0.5, 0.25]}).to_csv(
            run_dir / "metrics.csv", index=False
        )
    if gflops is not None:
        (run_dir / "results.json").write_text(json.dumps({"gflops_per_image": gflops}))
    return run_dir


def test_table_means_stderr_and_failures(compose, tmp_path):
    fake_run(compose, tmp_path, ["variant=otter", "seed=0"], {"train": [1, 1, 0, 1], "unseen": [1, 0, 0, 1]})
    fake_run(compose, tmp_path, ["variant=otter", "seed=1"], {"train": [1, 1, 1, 1], "unseen": [0, 0, 1, 1]})
    fake_run(compose, tmp_path, ["variant=dfp", "seed=0"], {"train": [0, 1, 0, 1], "unseen": [0, 0, 0, 0]})
    fake_run(compose, tmp_path, ["variant=dfp", "seed=1"], {}, state="failed")
    out = tables.main([str(tmp_path)])
    md = (out / "table.md").read_text()
    # OTTER train: 7 of 8 successes pooled over two seeds.
    x = np.array([1, 1, 0, 1, 1, 1, 1, 1], float)
    expected = f"{100 * x.mean():.1f}% ± {100 * x.std(ddof=1) / np.sqrt(8):.1f}%"
    otter_row = next(line for line in md.splitlines() if line.startswith("| OTTER |"))
    assert expected in otter_row
    assert "1 run(s) not counted" in md and "failed: boom" in md
    assert r"\begin{tabular}" in (out / "table.tex").read_text()
    status = pd.read_csv(out / "runs.csv")
    assert sorted(status["state"]) == ["done", "done", "done", "failed"]


def test_broken_status_or_eval_index_lists_the_run_as_broken_naming_it(compose, tmp_path):
    good = fake_run(compose, tmp_path, ["variant=otter", "seed=0"], {"train": [1, 0]})
    bad = fake_run(compose, tmp_path, ["variant=otter", "seed=1"], {"train": [1, 1]})
    torn_index = fake_run(compose, tmp_path, ["variant=otter", "seed=2"], {"train": [1, 1]})
    (bad / "status.json").write_text('{"state": "do')  # torn
    (torn_index / "eval" / "index.json").write_text('{"latest": ')
    runs = load_runs(tmp_path).runs.set_index("run_dir")
    assert runs.loc[str(good), "state"] == "done"
    assert runs.loc[str(bad), "state"] == "broken"
    assert f"{bad / 'status.json'} is not valid JSON" in runs.loc[str(bad), "error"]
    assert runs.loc[str(torn_index), "state"] == "broken"
    assert f"{torn_index / 'eval' / 'index.json'} is damaged" in runs.loc[str(torn_index), "error"]
    assert "delete it" in runs.loc[str(torn_index), "error"]


def test_mixed_configs_refused(compose, tmp_path):
    fake_run(compose, tmp_path, ["variant=otter"], {"train": [1], "unseen": [0]})
    fake_run(compose, tmp_path, ["variant=dfp", "train.steps=7"], {"train": [1], "unseen": [0]})
    with pytest.raises(ValueError, match="train.steps"):
        tables.main([str(tmp_path)])


def test_runs_apart_only_in_settings_outside_their_identity_share_a_table(compose, tmp_path):
    """workers (and the other volatile keys) change the speed, not the run: a run made before the key
    existed (no workers in its config) and one with workers=2 are seeds of one row."""
    old = fake_run(compose, tmp_path, ["variant=otter", "seed=0"], {"train": [1], "unseen": [0]})
    fake_run(compose, tmp_path, ["variant=otter", "seed=1", "workers=2", "precision=bf16"],
             {"train": [0], "unseen": [1]})
    cfg = (old / "config.yaml").read_text()
    (old / "config.yaml").write_text("".join(line for line in cfg.splitlines(True)
                                             if not line.startswith("workers:")))
    md = (tables.main([str(tmp_path)]) / "table.md").read_text()
    assert "| OTTER |" in md and "50.0%" in md


def test_scaling_curve(compose, tmp_path):
    for enc, g, p in (("emb_tiny", 0.1, 0.2), ("emb_small", 0.4, 0.5), ("emb_base", 1.6, 0.9)):
        outcomes = [1] * int(10 * p) + [0] * (10 - int(10 * p))
        fake_run(
            compose,
            tmp_path,
            ["variant=otter", f"encoder={enc}"],
            {"train": outcomes, "unseen": outcomes},
            gflops=g,
        )
    out = scaling.main([str(tmp_path)])
    frame = pd.read_csv(out / "scaling.csv")
    assert list(frame[frame.split == "train"]["gflops"]) == [0.1, 0.4, 1.6]
    assert list(frame[frame.split == "train"]["mean"]) == pytest.approx([0.2, 0.5, 0.9])
    assert (out / "scaling.png").stat().st_size > 1000 and (out / "scaling.pdf").exists()


def test_no_runs_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no runs"):
        load_runs(tmp_path)


def test_mean_and_stderr_rounded_alike():
    from analysis.stats import fmt_pct

    assert fmt_pct(0.025, 0.025) == "2.5% ± 2.5%"  # not "2% ± 2.5%"
    assert fmt_pct(0.875, 0.125) == "87.5% ± 12.5%"
    assert fmt_pct(0.025, 0.025, digits=0) == "2% ± 2%"
    assert fmt_pct(0.5, float("nan")) == "50.0%"
