"""The one evaluator: every task of the train and unseen suites, ``episodes_per_task`` episodes each.

Layout seeds are derived from (run seed, suite, task, episode) with a tag that keeps them apart from
the demo seeds, so evaluation scenes are never training scenes. Finished waves are appended to
``episodes.partial.csv`` (tagged with the evaluation key: checkpoint and eval config), so a crashed
or preempted evaluation resumes with the episodes it still lacks (a torn last line, from a kill while a
wave was appended, is dropped and its episode run again); ``episodes.csv`` and ``summary.csv`` are
written atomically once every episode is in, all in the evaluation's own folder
(``evaluation.results``: ``eval/<name>-<key>/`` of the run).
"""

from __future__ import annotations

import json
import logging
import re
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from tqdm.auto import tqdm

from otter_exp.evaluation.metrics import EPISODE_COLUMNS, summarize
from otter_exp.evaluation.rollout import EpisodeSpec, run_wave
from otter_exp.evaluation.video import side_by_side, write_video
from otter_exp.runtime.appfiles import AppFileError, drop_torn_tail, read_csv, read_json
from otter_exp.runtime.preempt import Preempted, SigtermFlag
from otter_exp.runtime.rundir import atomic_write_text

EPISODES = "episodes.csv"
SUMMARY = "summary.csv"
PARTIAL = "episodes.partial.csv"
KEY_FILE = "eval_key.json"
_EVAL_TAG = zlib.crc32(b"otter-exp-eval")

log = logging.getLogger(__name__)


def eval_seed(seed: int, suite: str, task_index: int, episode: int) -> int:
    ss = np.random.SeedSequence([_EVAL_TAG, seed, zlib.crc32(suite.encode()), task_index, episode])
    return int(ss.generate_state(1)[0] % (2**31 - 1))


def plan_episodes(splits: dict[str, list[tuple[str, int]]], *, episodes_per_task: int, seed: int,
                  videos_per_task: int) -> list[EpisodeSpec]:
    """splits: split -> [(suite, number of tasks)] -> every episode to run, in a fixed order."""
    if episodes_per_task < 1:
        raise ValueError(f"eval.episodes_per_task={episodes_per_task} must be >= 1")
    out = []
    for split, suites in splits.items():
        for suite, n_tasks in suites:
            for t in range(n_tasks):
                for k in range(episodes_per_task):
                    out.append(EpisodeSpec(split, suite, t, k, eval_seed(seed, suite, t, k),
                                           video=k < videos_per_task))
    return out


def _spec_key(r) -> tuple:
    return (str(r["split"]), str(r["suite"]), int(r["task_index"]), int(r["episode"]), int(r["seed"]))


_RESTART = "delete {} and rerun: the evaluation starts over"


def _same_key(key_file: Path, eval_key: dict) -> bool:
    """Whether the partial file belongs to this evaluation; an unreadable key file means start over."""
    try:
        return read_json(key_file, "starting the evaluation over") == eval_key
    except AppFileError as e:
        log.warning("eval: %s", e)
        return False


def _done_episodes(partial: Path) -> set[tuple]:
    """The episodes the partial file holds, after dropping a torn last line (a kill mid-append)."""
    dropped = drop_torn_tail(partial)
    if dropped:
        log.warning("eval: dropped the torn last line of %s (%d bytes); its episode runs again", partial,
                    dropped)
    if partial.stat().st_size == 0:
        return set()
    prev = read_csv(partial, _RESTART.format(partial), keep_default_na=False)
    try:
        return {_spec_key(r) for _, r in prev.iterrows()}
    except (KeyError, ValueError) as e:
        fix = _RESTART.format(partial)
        raise AppFileError(f"{partial} is damaged ({type(e).__name__}: {e}); {fix}") from e


def evaluate(
    policy,
    plan: list[EpisodeSpec],
    *,
    make_env: Callable[[str, int], object],
    out_dir: str | Path,
    eval_key: dict,
    num_envs: int,
    cameras: list[str],
    max_steps: int,
    device: torch.device,
    video_format: str = "gif",
    fps: float = 10.0,
    show_progress: bool = True,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Run ``plan``; ``make_env(suite, n)`` builds a batched env of n sub-envs (the pipeline's: TorchRL's
    threaded env pool, ``envpool``) -> (episodes, summary), written into ``out_dir`` (the
    pipeline gives each evaluation its own: ``evaluation.results``). The policy must be on ``device``
    already. SIGTERM ends the evaluation after the current wave (its episodes kept) with
    ``EvalPreempted``; rerun to resume."""
    params = next(iter(policy.parameters()), None)
    if params is not None and params.device.type != torch.device(device).type:
        raise ValueError(f"the policy is on {params.device}, the evaluation runs on {device}: move it first")
    with SigtermFlag() as sigterm:
        return _evaluate(policy, plan, make_env=make_env, out=Path(out_dir), eval_key=eval_key,
                         num_envs=num_envs, cameras=cameras, max_steps=max_steps,
                         video_format=video_format, fps=fps, show_progress=show_progress, sigterm=sigterm)


class EvalPreempted(Preempted):
    """Evaluation stopped on SIGTERM; the finished episodes are in the partial file."""

    def __init__(self, done: int, total: int, path: Path):
        RuntimeError.__init__(self, f"evaluation preempted (SIGTERM) after {done} of {total} episodes, "
                                    f"kept in {path}; rerun the same command to resume")
        self.step, self.path, self.episodes = None, path, done


def _evaluate(policy, plan, *, make_env, out: Path, eval_key, num_envs, cameras, max_steps,
              video_format, fps, show_progress, sigterm) -> tuple[pd.DataFrame, pd.DataFrame]:
    out.mkdir(parents=True, exist_ok=True)
    partial = out / PARTIAL
    key_file = out / KEY_FILE
    done: set[tuple] = set()
    if partial.exists() and key_file.exists() and _same_key(key_file, eval_key):
        done = _done_episodes(partial)
        log.info("eval: resuming, %d of %d episodes already done", len(done), len(plan))
    else:
        partial.unlink(missing_ok=True)
        atomic_write_text(key_file, json.dumps(eval_key, sort_keys=True))
    todo = [s for s in plan if _spec_key(s.__dict__) not in done]

    policy.eval()
    bar = tqdm(total=len(plan), initial=len(plan) - len(todo), desc="eval", unit="ep", dynamic_ncols=True,
               disable=None if show_progress else True)  # None: a bar only on a terminal
    finished = len(plan) - len(todo)
    by_suite: dict[str, list[EpisodeSpec]] = {}
    for s in todo:
        by_suite.setdefault(s.suite, []).append(s)
    for suite, specs in by_suite.items():
        n = min(num_envs, len(specs))
        env = make_env(suite, n)
        try:
            for i in range(0, len(specs), n):
                wave = specs[i:i + n]
                real = len(wave)
                wave = wave + [wave[-1]] * (n - real)  # pad the last wave; the extra rows are dropped
                rows, videos = run_wave(env, policy, wave, cameras=cameras, max_steps=max_steps)
                rows = rows[:real]
                for j, frames in videos.items():
                    if j < real:
                        s = wave[j]
                        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{s.split}-{rows[j]['task']}-ep{s.episode}")
                        write_video(out / "videos" / name, side_by_side(frames), fps=fps, fmt=video_format)
                df = pd.DataFrame(rows, columns=list(EPISODE_COLUMNS))
                header = not partial.exists() or partial.stat().st_size == 0
                with open(partial, "a") as f:
                    df.to_csv(f, header=header, index=False)
                    f.flush()
                bar.update(real)
                finished += real
                if bar.disable:
                    log.info("eval: %s %d/%d episodes, success so far %.2f in this wave", suite,
                             min(i + n, len(specs)), len(specs), df["success"].mean())
                if sigterm.set:
                    raise EvalPreempted(finished, len(plan), partial)
        finally:
            if not getattr(env, "is_closed", False):  # a never-started env is closed already
                env.close()
    bar.close()

    episodes = read_csv(partial, _RESTART.format(partial), keep_default_na=False)
    order = {_spec_key(s.__dict__): i for i, s in enumerate(plan)}
    episodes = episodes[[(_spec_key(r) in order) for _, r in episodes.iterrows()]]
    episodes = episodes.assign(_o=[order[_spec_key(r)] for _, r in episodes.iterrows()]).sort_values("_o")
    episodes = episodes.drop(columns="_o").drop_duplicates(["split", "suite", "task_index", "episode"])
    if len(episodes) != len(plan):
        raise RuntimeError(f"evaluation finished with {len(episodes)} of {len(plan)} episodes")
    summary = summarize(episodes)
    atomic_write_text(out / EPISODES, episodes.to_csv(index=False))
    atomic_write_text(out / SUMMARY, summary.to_csv(index=False))
    partial.unlink(missing_ok=True)
    return episodes, summary
