"""The evaluation stage: the run's final checkpoint, checked against the weights hash training recorded,
evaluated into the evaluation's own folder (``evaluation.results``), then ``results.json`` and the
results table.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from otter_exp.evaluation.results import EXECUTION_KEYS
from otter_exp.factories import make_env_factory
from otter_exp.runconfig import is_oracle
from otter_exp.runtime.appfiles import read_csv, read_json
from otter_exp.runtime.checkpoint import (
    CKPT_DIR,
    STATE,
    WEIGHTS,
    DamagedCheckpointError,
    latest_checkpoint,
    load_checkpoint,
    weights_digest,
)
from otter_exp.runtime.integrity import IntegrityError, stable_hash
from otter_exp.runtime.rundir import atomic_write_text
from otter_exp.runtime.status import PipelineError, Products

log = logging.getLogger(__name__)


def execution_overrides(eval_cfg) -> dict:
    """The execution settings an evaluation overrides (``set_execution`` keywords), none if unset."""
    return {arg: eval_cfg.get(key) for key, arg in EXECUTION_KEYS.items() if eval_cfg.get(key) is not None}


def stage_eval(cfg, policy, run_dir: Path, products: Products, device: torch.device, make_env=None):
    """Evaluate the final checkpoint into the evaluation's own folder (``evaluation.results``), reusing
    it when this evaluation (same weights, eval and tasks settings, seed, precision) already finished.
    -> (episodes, summary, key)."""
    from otter_exp.envs.tasks import get_suite
    from otter_exp.evaluation import results as R
    from otter_exp.evaluation.evaluator import EvalPreempted, evaluate, plan_episodes

    ckpt = latest_checkpoint(run_dir / CKPT_DIR)
    fix = (f"delete {ckpt} and rerun with stage=train (or all): training resumes from the previous kept "
           "checkpoint (from the start if none is left) and trains the remaining steps again")
    state = read_json(ckpt / STATE, fix, default={}) if ckpt else {}
    if not state.get("final"):
        raise PipelineError(f"{run_dir} has no final checkpoint to evaluate: run stage=train (or all) first")
    weights = weights_digest(ckpt)  # a full read of the weights, compared with the hash recorded by training
    recorded = products.get("train")
    same_ckpt = Path(recorded.get("checkpoint") or "").name == ckpt.name
    if same_ckpt and recorded.get("weights") not in (None, weights):
        raise IntegrityError(f"the final weights {ckpt / WEIGHTS} are damaged: sha256 {weights}... differs "
                             f"from {recorded['weights']}... recorded in {products.path} when training "
                             f"ended; {fix}")
    try:
        load_checkpoint(ckpt, policy=policy)  # also checks the files against state.json's digests
    except DamagedCheckpointError as err:
        raise DamagedCheckpointError(f"{err}; {fix}") from err
    policy.to(device)
    e = cfg.eval
    execution = execution_overrides(e)
    if execution:
        policy.set_execution(**execution)
    eval_settings = {k: v for k, v in OmegaConf.to_container(e, resolve=True).items()
                     if k not in EXECUTION_KEYS or v is not None}  # unset overrides: keys as before
    key = {"weights": weights, "eval": eval_settings,
           "tasks": OmegaConf.to_container(cfg.tasks, resolve=True), "seed": int(cfg.seed)}
    if cfg.precision != "fp32":  # in the key only when set: float32 evaluations keep their keys
        policy.set_inference_dtype(cfg.precision)
        key["precision"] = cfg.precision
    R.adopt_legacy(run_dir)
    out = R.eval_dir(run_dir, key)
    if (out / R.SUMMARY).is_file():
        log.info("eval: reusing %s", out)
        redo = f"remove {out} and rerun: the evaluation runs again"
        return (read_csv(out / R.EPISODES, redo, keep_default_na=False), read_csv(out / R.SUMMARY, redo),
                key)
    splits = {"train": [(s, len(get_suite(s))) for s in cfg.tasks.train_suites],
              "unseen": [(s, len(get_suite(s))) for s in cfg.tasks.unseen_suites]}
    plan = plan_episodes({k: v for k, v in splits.items() if v}, episodes_per_task=int(e.episodes_per_task),
                         seed=int(cfg.seed), videos_per_task=int(e.videos_per_task))
    t0 = time.perf_counter()
    R.record(run_dir, key, "running")
    try:
        episodes, summary = evaluate(
            policy, plan, make_env=make_env or make_env_factory(cfg), out_dir=out, eval_key=key,
            num_envs=int(e.num_envs), cameras=sorted(cfg.data.cameras), max_steps=int(cfg.tasks.max_steps),
            device=device, video_format=e.video_format, fps=float(cfg.tasks.control_hz))
    except EvalPreempted as err:
        R.record(run_dir, key, "preempted", episodes=err.episodes)
        raise
    products.set("eval", {"key": stable_hash(key), "dir": str(out), "episodes": len(episodes),
                          "seconds": round(time.perf_counter() - t0, 1)})
    return episodes, summary, key


def write_results(cfg, encoder, policy, summary, run_dir: Path, key: dict,
                  products: Products) -> float | None:
    """results.json in the evaluation's folder, which then becomes the run's latest evaluation; the
    results table is logged. -> the train-split success rate."""
    from otter_exp.evaluation import results as R
    from otter_exp.evaluation.metrics import REASONS, format_table, reason_column

    split = summary[summary["level"] == "split"].set_index("split")
    res = {
        "success": {s: float(split.loc[s, "success_mean"]) for s in split.index},
        "success_stderr": {s: float(split.loc[s, "success_stderr"]) for s in split.index},
        "score": {s: float(split.loc[s, "score_mean"]) for s in split.index},
        "gflops_per_image": 0.0 if is_oracle(cfg) else encoder.flops_per_image() / 1e9,  # oracle: no images
        "trainable_params": sum(p.numel() for p in policy.parameters() if p.requires_grad),
        "train": products.get("train").get("final_metrics", {}),
        # why episodes ended: share per reason, and the first grasp's mean xy distance to the target (m)
        "end_reasons": {s: {r: float(split.loc[s, reason_column(r)]) for r in REASONS
                            if reason_column(r) in split.columns} for s in split.index},
        "grasp_xy_mean": {s: float(split.loc[s, "grasp_xy_mean"]) for s in split.index
                          if "grasp_xy_mean" in split.columns},
    }
    out = R.eval_dir(run_dir, key)
    results_file = out / R.RESULTS
    try:
        kept = json.loads(results_file.read_text())
    except (OSError, ValueError):
        kept = None  # none yet, or damaged: written (again)
    if kept != res:  # a reused evaluation keeps its file as it is
        atomic_write_text(results_file, json.dumps(res, indent=1))
    R.record(run_dir, key, "done")
    log.info("\nresults (%s):\n%s", out, format_table(summary))
    return res["success"].get("train")
