"""ablation=oracle_state through the app: it refuses what it cannot express before any work starts,
skips the image cache, and records why its evaluation episodes ended."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from otter_exp import pipeline
from otter_exp.data import collect as C
from otter_exp.data.dataset import DatasetWriter, synthetic_episode
from otter_exp.evaluation.results import find_eval
from tests.conftest import TINY
from tests.conftest import compose_config as compose

ORACLE = [*TINY, "ablation=oracle_state"]


@pytest.mark.parametrize("override, setting", [
    ("tasks.unseen_suites=[poke_unseen]", "tasks.unseen_suites"),
    ("tasks.train_suites=[pnp_train,drawer_train]", "tasks.train_suites"),
    ("data.mixture=[{suite: pour_train, episodes: 2}]", "data.mixture"),
])
def test_suite_whose_state_is_undefined_fails_at_start(tmp_path, override, setting):
    cfg = compose([*ORACLE, override, f"out_dir={tmp_path / 'run'}", f"data_root={tmp_path / 'data'}"])
    with pytest.raises(pipeline.PipelineError, match=rf"oracle_state: {setting} .*primitive"):
        pipeline.run(cfg)
    assert not (tmp_path / "run").exists() and not (tmp_path / "data").exists()


def test_dataset_without_state_is_refused_naming_the_setting(tmp_path):
    cfg = compose([*ORACLE, f"out_dir={tmp_path / 'run'}", f"data_root={tmp_path / 'data'}"])
    size, cams = int(cfg.encoder.image_size), list(cfg.data.cameras)
    fields = C.key_fields(cfg.data, size, cams, int(cfg.data.max_steps))
    meta = {k: v for k, v in fields.items() if k not in ("format_version", "image_size", "cameras")}
    rng = np.random.default_rng(0)
    with DatasetWriter(tmp_path / "old", cameras=cfg.data.cameras, image_size=cfg.encoder.image_size,
                       meta=meta) as w:
        w.add_episode(synthetic_episode(rng, length=5, cameras=cfg.data.cameras,
                                        image_size=cfg.encoder.image_size))
        w.finalize()
    cfg = compose([*ORACLE, f"out_dir={tmp_path / 'run'}", f"data_root={tmp_path / 'data'}",
                   f"data.path={tmp_path / 'old'}"])
    with pytest.raises(pipeline.PipelineError, match="oracle_state.*without the privileged state"):
        pipeline.run(cfg)
    assert not (tmp_path / "data").exists()


def test_oracle_cannot_train_an_encoder(tmp_path):
    cfg = compose([*ORACLE, "ablation.finetune_encoder=true", f"out_dir={tmp_path / 'run'}"])
    with pytest.raises(ValueError, match="step_input=oracle_state"):
        pipeline.run(cfg)


def test_tiny_oracle_run_skips_the_cache_and_records_end_reasons(tmp_path, logged):
    cfg = compose([*ORACLE, f"out_dir={tmp_path / 'run'}", f"data_root={tmp_path / 'data'}",
                   "eval.episodes_per_task=1", "tasks.unseen_suites=[]"])
    pipeline.run(cfg)
    run = tmp_path / "run"
    products = json.loads((run / "products.json").read_text())
    assert products["cache"]["path"] is None and not (tmp_path / "data" / "features").exists()
    ev = find_eval(run)
    eps = pd.read_csv(ev / "episodes.csv")
    assert {"end_reason", "lifted", "lift_step", "grasp_xy"} <= set(eps.columns)
    assert eps["end_reason"].isin(["success", "never lifted", "lifted and dropped", "wrong object",
                                   "time limit after lift", "physics failure"]).all()
    summary = pd.read_csv(ev / "summary.csv")
    split = summary[summary["level"] == "split"].iloc[0]
    shares = [c for c in summary.columns if c.startswith("reason_")]
    assert split[shares].sum() == pytest.approx(1.0)
    res = json.loads((ev / "results.json").read_text())
    assert res["gflops_per_image"] == 0.0 and sum(res["end_reasons"]["train"].values()) == pytest.approx(1.0)
    assert "train: " in logged()
