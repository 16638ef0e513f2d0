"""The app end to end on the tiny config (real world, real model with random encoder weights), its
product reuse, resume after a kill, and the bad inputs that must fail clearly and overwrite nothing."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest
import torch
from hydra.errors import MissingConfigException

from otter_exp import pipeline
from otter_exp.evaluation.results import find_eval
from otter_exp.runconfig import pretrain_data_config
from otter_exp.runtime.rundir import RunDirError
from tests.conftest import CONF, TINY
from tests.conftest import compose_config as compose

EPISODE_COLUMNS = ["split", "suite", "task", "task_index", "episode", "seed", "instruction", "score",
                   "success", "length", "wall_s", "end_reason", "lifted", "lift_step", "grasp_xy"]


def _files(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_end_to_end_tiny_run_writes_every_product(tiny_run, logged):
    root, cfg, result = tiny_run
    run = root / "run"
    ev = find_eval(run)  # the evaluation's own folder, eval/<eval name>-<key>
    assert ev is not None and ev.parent == run / "eval" and ev.name.startswith("tiny-")
    for f in ("run.json", "config.yaml", "products.json", "status.json", "metrics.csv"):
        assert (run / f).is_file(), f
    for f in ("results.json", "episodes.csv", "summary.csv", "eval_key.json"):
        assert (ev / f).is_file(), f
    assert not (run / ".lock").exists()  # the run lock is gone with its holder
    assert json.loads((run / "status.json").read_text())["state"] == "done"
    eps = pd.read_csv(ev / "episodes.csv")
    assert list(eps.columns) == EPISODE_COLUMNS
    assert set(eps["split"]) == {"train", "unseen"} and len(eps) == 10 + 7  # one episode per task
    assert eps["length"].between(1, cfg.tasks.max_steps).all()
    summ = pd.read_csv(ev / "summary.csv")
    assert {"split", "success_mean", "success_stderr", "success_ci95_low"} <= set(summ.columns)
    assert result == pytest.approx(eps.loc[eps["split"] == "train", "success"].mean())
    m = pd.read_csv(run / "metrics.csv")
    assert list(m["step"]) == [2, 4, 6] and m["loss"].notna().all()
    products = json.loads((run / "products.json").read_text())
    assert {"collect", "cache", "train", "eval"} <= set(products)
    assert products["cache"]["bytes"] > 0
    results = json.loads((ev / "results.json").read_text())
    assert results["gflops_per_image"] > 0 and set(results["success"]) == {"train", "unseen"}

    # Rerunning the same command reuses every product: no step trained, no episode rolled out again.
    before = _files(run / "eval")
    first_seconds = json.loads((run / "status.json").read_text())["seconds"]
    logged()
    assert pipeline.run(cfg) == result
    out = logged()
    assert "reusing dataset" in out or "collect: dataset" in out
    assert "feature cache: reusing" in out and "eval: reusing" in out and "resumed from" in out
    assert "train:" in out and "samples/s" not in out
    assert "success" in out and "±" in out  # the results table
    assert _files(run / "eval") == before
    # The reused stages were timed again; the first call's stage times are kept beside them, unchanged.
    # (Comparing the two train times was flaky: resuming loads the encoder and policy, which takes as
    # long as the 6 steps of this tiny run; 0.6 s both, seen in CI.)
    status = json.loads((run / "status.json").read_text())
    assert status["earlier_calls"][-1] == first_seconds
    assert set(first_seconds) == {"collect", "cache", "train", "eval"}


def test_resume_after_kill_matches_the_uninterrupted_run(tiny_run):
    root, cfg, _ = tiny_run
    out = root / "killed"
    cfg2 = compose([*TINY, f"out_dir={out}", f"data_root={root / 'data'}", "stage=train"])

    def kill(step):
        if step == 5:
            raise KeyboardInterrupt("simulated kill")

    with pytest.raises(KeyboardInterrupt):
        pipeline.run(cfg2, on_step=kill)
    failed = json.loads((out / "status.json").read_text())
    assert failed["state"] == "failed" and set(failed["seconds"]) == {"collect", "cache", "train"}
    pipeline.run(cfg2)
    assert json.loads((out / "status.json").read_text())["earlier_calls"] == [failed["seconds"]]
    # The uninterrupted reference is trained here, in the same process state (torch threads decide
    # float reduction order), from the same products.
    whole = root / "uninterrupted"
    pipeline.run(compose([*TINY, f"out_dir={whole}", f"data_root={root / 'data'}", "stage=train"]))
    ref = pd.read_csv(whole / "metrics.csv")
    got = pd.read_csv(out / "metrics.csv")
    pd.testing.assert_series_equal(got["loss"], ref["loss"])
    pd.testing.assert_series_equal(got["step"], ref["step"])
    # Weights equal up to float rounding: multi-threaded reductions may differ in the last bit under
    # load (measured: one element 1 ulp apart while every logged loss was equal); a wrong resume (RNG,
    # optimizer state, data order) moves the weights by orders of magnitude more. Attention key biases
    # are left out: softmax over keys ignores them, so their gradient is rounding noise, which Adam
    # scales up to full-size steps (measured: text_pool.blocks.0.k.bias apart by ~lr).
    from safetensors.torch import load_file

    ref_w = load_file(str(whole / "checkpoints" / "step_0000006" / "weights.safetensors"))
    got_w = load_file(str(out / "checkpoints" / "step_0000006" / "weights.safetensors"))
    assert ref_w.keys() == got_w.keys()
    for k in ref_w:
        a, b = got_w[k], ref_w[k]
        if k.endswith(".k.bias"):
            continue
        if k.endswith("qkv.bias"):  # fused [q, k, v]: drop the key third
            w = a.shape[0] // 3
            a, b = torch.cat([a[:w], a[2 * w:]]), torch.cat([b[:w], b[2 * w:]])
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7, msg=lambda m, k=k: f"{k}: {m}")


def test_output_directory_holding_another_run_is_refused(tiny_run):
    root, _, _ = tiny_run
    before = _files(root / "run")
    other = compose([*TINY, f"out_dir={root / 'run'}", f"data_root={root / 'data'}", "seed=1"])
    with pytest.raises(RunDirError, match="different run.*seed"):
        pipeline.run(other)
    assert _files(root / "run") == before


@pytest.mark.parametrize("field,value", [("mixture", [{"suite": "pnp_unseen", "episodes": 4}]),
                                         ("format_version", 0)])
def test_dataset_of_another_suite_or_format_version_is_refused(tiny_run, tmp_path, field, value):
    from otter_exp.data.dataset import DatasetMismatchError

    root, _, _ = tiny_run
    products = json.loads((root / "run" / "products.json").read_text())
    ds = tmp_path / "other_ds"
    shutil.copytree(products["collect"]["path"], ds)
    manifest = json.loads((ds / "manifest.json").read_text())
    manifest[field] = value
    (ds / "manifest.json").write_text(json.dumps(manifest))
    before = _files(ds)
    cfg = compose([*TINY, f"out_dir={tmp_path / 'run'}", f"data_root={root / 'data'}", f"data.path={ds}",
                   "stage=collect"])
    with pytest.raises(DatasetMismatchError, match=field):
        pipeline.run(cfg)
    assert _files(ds) == before


def test_cache_that_does_not_match_is_refused(tiny_run, tmp_path):
    from otter_exp.data.cache import CacheError

    root, _, _ = tiny_run
    data = tmp_path / "data"
    shutil.copytree(root / "data", data)
    cache_dir = Path(json.loads((root / "run" / "products.json").read_text())["cache"]["path"])
    meta_file = data / "features" / cache_dir.name / "meta.json"
    meta = json.loads(meta_file.read_text())
    meta["key"]["weights_id"] = "another-encoder"
    meta_file.write_text(json.dumps(meta))
    before = _files(data / "features")
    cfg = compose([*TINY, f"out_dir={tmp_path / 'run'}", f"data_root={data}", "stage=cache"])
    with pytest.raises(CacheError, match="weights_id"):
        pipeline.run(cfg)
    assert _files(data / "features") == before


def test_checkpoint_of_another_architecture_is_refused(tiny_run, tmp_path):
    from otter_exp.runtime.checkpoint import CheckpointError

    root, _, _ = tiny_run
    before = _files(root / "run" / "checkpoints")
    cfg = compose([*TINY, f"out_dir={tmp_path / 'run'}", f"data_root={root / 'data'}", "stage=train",
                   "policy.n_layers=2", f"train.init_from={root / 'run'}"])
    with pytest.raises(CheckpointError, match="another architecture.*n_layers"):
        pipeline.run(cfg)
    assert _files(root / "run" / "checkpoints") == before
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_run_on_changed_inputs_is_refused(tiny_run, tmp_path):
    root, _, _ = tiny_run
    run = tmp_path / "run"
    shutil.copytree(root / "run", run)
    products = json.loads((run / "products.json").read_text())
    products["collect"]["content_hash"] = "0" * 32
    (run / "products.json").write_text(json.dumps(products))
    cfg = compose([*TINY, f"out_dir={run}", f"data_root={root / 'data'}"])
    with pytest.raises(pipeline.PipelineError, match="dataset content"):
        pipeline.run(cfg)


def test_eval_stage_without_a_trained_run_fails_clearly(tmp_path):
    cfg = compose([*TINY, f"out_dir={tmp_path / 'run'}", f"data_root={tmp_path / 'data'}", "stage=eval"])
    with pytest.raises(pipeline.PipelineError, match="no final checkpoint"):
        pipeline.run(cfg)


def test_summary_stage_prints_the_model_summary(logged, tmp_path):
    cfg = compose(["stage=summary", f"out_root={tmp_path}"])
    assert pipeline.run(cfg) is None
    assert "trainable_params=" in logged()
    assert not any(tmp_path.iterdir())


def test_ddp_with_two_cpu_processes(tiny_run, tmp_path):
    """torchrun, 2 gloo processes: one run directory written by rank 0, per-rank data streams."""
    import os
    import subprocess
    import sys

    from safetensors.torch import load_file

    root, _, _ = tiny_run
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(CONF.parent)}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port=29731",
           "-m", "otter_exp", *TINY, f"out_dir={out}", f"data_root={root / 'data'}", "stage=train"]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert p.stdout.count("run: ") == 1 and "world_size=2" in p.stdout  # rank 0 logs alone
    m = pd.read_csv(out / "metrics.csv")
    assert list(m["step"]) == [2, 4, 6]
    state = json.loads((out / "checkpoints" / "step_0000006" / "state.json").read_text())
    assert state["extra"]["world_size"] == 2
    gens = state["rng"]["generators"]
    assert gens["data_rank0"] != gens["data_rank1"]  # seeds offset per rank
    # Same initial weights and global batch, other samples: close to, not equal to, the 1-process run.
    w = load_file(str(out / "checkpoints" / "step_0000006" / "weights.safetensors"))
    ref = load_file(str(root / "run" / "checkpoints" / "step_0000006" / "weights.safetensors"))
    assert w.keys() == ref.keys() and any(not torch.equal(w[k], ref[k]) for k in w)


def test_pretrain_then_finetune(tiny_run, tmp_path, logged):
    root, _, _ = tiny_run
    run = tmp_path / "pre"
    cfg = compose([*TINY, f"out_dir={run}", f"data_root={root / 'data'}", "stage=train",
                   "data@pretrain_data=tiny", "train.pretrain_steps=3"])
    pipeline.run(cfg)
    out = logged()
    assert list(pd.read_csv(run / "pretrain" / "metrics.csv")["step"]) == [2, 3]
    assert list(pd.read_csv(run / "metrics.csv")["step"]) == [2, 4, 6]
    assert f"initialised from {run / 'pretrain' / 'checkpoints' / 'step_0000003'}" in out
    products = json.loads((run / "products.json").read_text())
    assert products["pretrain"]["step"] == 3 and products["train"]["step"] == 6
    # The mixture is a data option composed by Hydra: an unknown one fails when the config is composed.
    with pytest.raises(MissingConfigException, match="nonexistent"):
        compose([*TINY, "data@pretrain_data=nonexistent"])
    # pretrain_data and train.init_from would both initialise the policy.
    with pytest.raises(ValueError, match="use one"):
        pipeline.run(compose([*TINY, f"out_dir={tmp_path / 'x'}", "data@pretrain_data=tiny",
                              f"train.init_from={run}"]))


def test_load_policy_from_a_run_directory_acts(tiny_run):
    from tensordict import TensorDict

    from otter_exp.evaluation.load import load_policy

    root, cfg, _ = tiny_run
    policy, run_cfg, ckpt = load_policy(root / "run", device="cpu")
    assert ckpt.name == "step_0000006" and run_cfg.seed == cfg.seed
    policy.reset(["put the red cube in the black bowl"] * 2)
    s = cfg.encoder.image_size
    obs = TensorDict({"proprio": torch.zeros(2, 10)}, batch_size=[2])
    for cam in cfg.data.cameras:
        obs["pixels", cam] = torch.zeros(2, s, s, 3, dtype=torch.uint8)
    assert policy.act(obs).shape == (2, 10)


def test_bf16_evaluation_and_loading(tiny_run, tmp_path):
    """precision=bf16 evaluates with the bf16 encoder and transformer, under its own eval key (a
    float32 evaluation is not reused for it); load_policy(precision="bf16") gives that policy."""
    from otter_exp.evaluation.load import load_policy

    root, cfg, _ = tiny_run
    run = tmp_path / "run"
    shutil.copytree(root / "run", run)
    before = json.loads((run / "products.json").read_text())["eval"]["key"]
    over = [*TINY, f"out_dir={run}", f"data_root={root / 'data'}", "stage=eval", "precision=bf16"]
    pipeline.run(compose(over))
    after = json.loads((run / "products.json").read_text())["eval"]
    assert after["key"] != before and after["episodes"] > 0
    policy, _, _ = load_policy(run, device="cpu", precision="bf16")
    assert policy.transformer.ln_f.weight.dtype == torch.bfloat16 and policy.inference_dtype == torch.bfloat16


def test_pretrain_episodes_scales_the_mixture_in_proportion(compose):
    cfg = compose(["data@pretrain_data=all", "train.pretrain_episodes=100"])
    full = pretrain_data_config(compose(["data@pretrain_data=all", "train.pretrain_episodes=null"]))
    data = pretrain_data_config(cfg)
    assert [m.suite for m in data.mixture] == [m.suite for m in full.mixture]
    total = sum(m.episodes for m in full.mixture)
    for m, f in zip(data.mixture, full.mixture):
        assert m.episodes == max(1, round(f.episodes * 100 / total))
    with pytest.raises(pipeline.PipelineError, match="fewer than"):
        pretrain_data_config(compose(["data@pretrain_data=all", "train.pretrain_episodes=1"]))


def test_training_uses_the_configured_cores(tiny_run):
    """``workers`` sets the training stage's torch threads (and the previous count comes back after);
    it is not part of the run's identity, so the same command with another count is the same run."""
    root, _, _ = tiny_run
    before = torch.get_num_threads()
    seen = []
    cfg = compose([*TINY, f"out_dir={root / 'threads'}", f"data_root={root / 'data'}", "stage=train",
                   f"workers={before + 1}"])
    pipeline.run(cfg, on_step=lambda step: seen.append(torch.get_num_threads()))
    assert seen and set(seen) == {before + 1}
    assert torch.get_num_threads() == before
    again = compose([*TINY, f"out_dir={root / 'threads'}", f"data_root={root / 'data'}", "stage=train",
                     "workers=1"])
    seen.clear()
    pipeline.run(again, on_step=lambda step: seen.append(step))
    assert seen == []  # the finished run was found and nothing trained again


def test_execution_overrides_evaluate_the_same_weights_under_their_own_key(tiny_run, tmp_path, monkeypatch):
    """eval.exec_horizon / eval.ensemble act at inference only: stage=eval with them runs the trained
    weights with that execution rule, into an evaluation folder of its own; unset, the key (and the
    folder) stays the one the run already has. analysis.grasps replays with the newest evaluation's rule."""
    from analysis import grasps
    from otter_exp.models.ensemble import TemporalEnsembler

    root, _, _ = tiny_run
    run = tmp_path / "run"
    shutil.copytree(root / "run", run)
    default_key = json.loads((run / "products.json").read_text())["eval"]["key"]
    base = [*TINY, f"out_dir={run}", f"data_root={root / 'data'}", "stage=eval"]
    pipeline.run(compose(base))
    assert json.loads((run / "products.json").read_text())["eval"]["key"] == default_key  # reused
    rules = set()
    bind = TemporalEnsembler.bind

    def recording_bind(self, buffers=None):
        rules.add((self.exec_horizon, self.mode))
        return bind(self, buffers)

    monkeypatch.setattr(TemporalEnsembler, "bind", recording_bind)
    pipeline.run(compose([*base, "eval.exec_horizon=1", "eval.ensemble=none"]))
    assert rules == {(1, "none")}
    after = json.loads((run / "products.json").read_text())["eval"]
    assert after["key"] != default_key and after["episodes"] > 0
    newest = grasps.newest_eval(run)
    assert grasps.execution_of(newest) == {"exec_horizon": 1, "ensemble": "none"}
    assert len(list((run / "eval").glob("*/episodes.csv"))) == 2
    # The index names it apart: selecting the option's name keeps the default rule's evaluation.
    from otter_exp.evaluation.results import find_eval

    assert find_eval(run) == newest
    assert find_eval(run, "tiny+exec_horizon=1+ensemble=none") == newest
    assert find_eval(run, "tiny") != newest and find_eval(run, "tiny") is not None
    assert grasps.newest_eval(run, "tiny") == find_eval(run, "tiny")
    assert grasps.execution_of(grasps.newest_eval(run, "tiny")) == {}
    with pytest.raises(grasps.GraspsError, match="no finished evaluation 'paper'"):
        grasps.newest_eval(run, "paper")
