"""Collect expert demonstrations for a data mixture, and reuse a dataset whose manifest matches.

Rollouts go through the world's episode loop (``envs.episode.TabletopTaskEnv``, the numpy core the
TorchRL env wraps): the same reset, clipping, physics and scoring, without the TensorDict
overhead per step, and with explicit control of the task and layout seed of every episode.

Episode ``i`` of a suite runs task ``i mod len(suite)`` (balanced tasks) with a layout seed derived
from (data seed, suite name, i, attempt); only episodes the expert solved are kept, a failure is
retried with the next attempt's seed and counted. Datasets live under
``<root>/demos-<name>-<key>`` where ``key = dataset_key(...)`` hashes everything that decides
their content; ``load_or_collect`` reuses a complete one whose manifest matches the key's fields
and rebuilds anything else, under a file lock so that two runs of a sweep do not collect twice.
Collection runs as the app's first stage (``python -m otter_exp stage=collect``), from the run config.
"""

from __future__ import annotations

import logging
import shutil
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from otter_exp.config import cfg_get
from otter_exp.data.dataset import (
    FORMAT_VERSION,
    STAGING_PREFIX,
    DatasetError,
    DatasetWriter,
    DemoDataset,
)
from otter_exp.data.expert_rollout import DartNoise, check_fade, episode_seed, rollout_expert
from otter_exp.data.mixtures import SuiteCount, as_records, check_mixture, mixture_tasks
from otter_exp.envs import catalog
from otter_exp.envs.catalog import DEFAULT_SPLIT
from otter_exp.envs.tasks import get_suite
from otter_exp.runtime.diskspace import disk_full, is_disk_full
from otter_exp.runtime.integrity import sources_hash, stable_hash
from otter_exp.runtime.locks import product_lock

log = logging.getLogger(__name__)

ENVS_DIR = Path(__file__).resolve().parents[1] / "envs"
MAX_ATTEMPTS = 5  # per kept episode; more failures than this means the expert or the task is broken
POOL_RESTARTS = 3  # new process pools after a collection worker died (a renderer segfault) before failing


# ----------------------------------------------------------------------------------------------
# Keys


def env_version() -> str:
    """The world's declared version if it has one, else a hash of its source files.

    Without a declared version any edit of ``otter_exp/envs`` (or geometry.py) invalidates datasets:
    conservative, since physics, layouts and experts all decide what a demo contains.
    """
    from otter_exp import envs

    declared = getattr(envs, "VERSION", None)
    if declared is not None:
        return f"v{declared}"
    files = sorted(ENVS_DIR.glob("*.py")) + [ENVS_DIR.parent / "geometry.py"]  # the env's pose maths too
    return "src-" + sources_hash(files, 12)


def tasks_version(mixture: list[SuiteCount]) -> str:
    """Hash of the task data (targets, places, distractor pools, phrasings) of every suite in the mixture,
    plus the catalog tables they refer to."""
    suites = {sc.suite: [asdict(t) for t in get_suite(sc.suite, DEFAULT_SPLIT).tasks] for sc in mixture}
    tables = {"colors": catalog.COLORS, "container_colors": catalog.CONTAINER_COLORS,
              "shapes": catalog.SHAPES, "sizes": catalog.SIZES, "containers": catalog.CONTAINERS}
    return stable_hash({"suites": suites, "catalog": tables}, 12)


def _embodiment_override(embodiment: str) -> str | None:
    """DataConfig.embodiment -> TabletopTaskEnv's override: "mixed" lets every task use its own."""
    from otter_exp.envs import scene_model

    if embodiment == "mixed":
        return None
    known = sorted(scene_model.PRIMARY_PLACEMENTS) + ["mixed"]
    if embodiment not in scene_model.PRIMARY_PLACEMENTS:
        raise KeyError(f"unknown embodiment {embodiment!r}; known: {', '.join(known)}")
    return embodiment


def key_fields(data_cfg: Any, image_size: int, cameras: list[str], max_steps: int) -> dict[str, Any]:
    """Everything that decides a dataset's content; stored in its manifest and compared on reuse."""
    mixture = check_mixture(data_cfg)
    embodiment = str(cfg_get(data_cfg, "embodiment", "default"))
    _embodiment_override(embodiment)
    if int(image_size) < 8:
        raise ValueError(f"image_size must be >= 8, got {image_size}")
    if int(max_steps) < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    cams = sorted(str(c) for c in cameras)
    if not cams:
        raise ValueError("cameras must name at least one camera")
    fields = {
        "format_version": FORMAT_VERSION,
        "mixture": as_records(mixture),
        "seed": int(cfg_get(data_cfg, "seed", 0)),
        "image_size": int(image_size),
        "cameras": cams,
        "max_steps": int(max_steps),
        "include_unseen": bool(cfg_get(data_cfg, "include_unseen", False)),
        "embodiment": embodiment,
        "env_version": env_version(),
        "tasks_version": tasks_version(mixture),
    }
    post = cfg_get(data_cfg, "post_success_steps", 0)
    if int(post) < 0:
        raise ValueError(f"data.post_success_steps must be >= 0, got {post}")
    noise = float(cfg_get(data_cfg, "dart_noise", 0.0))
    if not noise >= 0.0:  # also refuses NaN
        raise ValueError(f"data.dart_noise must be >= 0 (metres), got {noise}")
    fields["post_success_steps"] = int(post)
    fields["dart_noise"] = noise
    fade = cfg_get(data_cfg, "dart_fade", None)
    fade = check_fade(fade) if fade is not None else None
    # Only when set and not the expert's own band, so that the keys of existing datasets stay the same.
    if fade is not None and fade != (DartNoise.FADE_LO, DartNoise.FADE_HI):
        fields["dart_fade"] = list(fade)
    distractors = cfg_get(data_cfg, "distractors", None)
    if distractors is not None:  # only when set, so that the keys of existing datasets stay the same
        lo, hi = (int(d) for d in distractors)
        if not 0 <= lo <= hi:
            raise ValueError(f"data.distractors must be [lo, hi] with 0 <= lo <= hi, got {list(distractors)}")
        fields["distractors"] = [lo, hi]
    fields["key"] = stable_hash(fields, 12)
    return fields


def dataset_key(data_cfg: Any, image_size: int, cameras: list[str], max_steps: int) -> str:
    """Stable 12-hex-digit hash of everything that decides the dataset's content."""
    return key_fields(data_cfg, image_size, cameras, max_steps)["key"]


def dataset_dir(root: str | Path, data_cfg: Any, key: str) -> Path:
    return Path(root) / f"demos-{cfg_get(data_cfg, 'name', 'custom')}-{key}"


# ----------------------------------------------------------------------------------------------
# Rollouts


def _make_env(suite: str, *, seed: int, image_size: int, cameras: list[str], max_steps: int,
              embodiment: str | None, distractors: tuple[int, int] | None = None):
    from otter_exp.envs.episode import TabletopTaskEnv

    return TabletopTaskEnv(suite, seed=seed, image_size=image_size, cameras=tuple(cameras),
                           max_steps=max_steps, embodiment=embodiment, distractors=distractors)


EnvFactory = Callable[..., Any]


@dataclass
class CollectReport:
    episodes: int = 0
    steps: int = 0
    attempts: int = 0
    failures: Counter = field(default_factory=Counter)  # reason -> count
    seconds: float = 0.0

    @property
    def retries(self) -> int:
        return self.attempts - self.episodes

    def as_dict(self) -> dict[str, Any]:
        s = max(self.seconds, 1e-9)
        return {
            "episodes": self.episodes, "steps": self.steps, "attempts": self.attempts,
            "retries": self.retries, "failures": dict(self.failures), "seconds": round(self.seconds, 2),
            "episodes_per_s": round(self.episodes / s, 3), "steps_per_s": round(self.steps / s, 1),
        }


class ExpertFailure(RuntimeError):
    """The expert failed every attempt at one episode: the expert or the task is broken."""


@dataclass
class EpisodeResult:
    episode: dict[str, Any]  # the kept (successful) attempt, with "attempts" set
    failures: list[str]  # reasons of the failed attempts before it


def demo_episode(env, fields: Mapping[str, Any], suite: str, i: int, max_attempts: int) -> EpisodeResult:
    """Episode ``i`` of ``suite``: task ``i mod len(suite)``, retried with fresh layout seeds until the
    expert succeeds. Depends only on (fields, suite, i), so any worker may run it."""
    failures = []
    for attempt in range(max_attempts):
        out = rollout_expert(env, i % len(env.suite), episode_seed(fields["seed"], suite, i, attempt),
                             post_success_steps=int(fields.get("post_success_steps", 0)),
                             dart_noise=float(fields.get("dart_noise", 0.0)),
                             dart_fade=fields.get("dart_fade"))
        if out.success:
            out.episode["attempts"] = attempt + 1
            return EpisodeResult(out.episode, failures)
        failures.append(out.reason)
        log.info("%s episode %d attempt %d failed (%s), retrying", suite, i, attempt, out.reason)
    raise ExpertFailure(f"expert failed {max_attempts} times on {suite} episode {i} (task "
                        f"{out.episode['task']!r}); reasons: {failures}")


class _EnvCache:
    """One env at a time, rebuilt when the suite changes (jobs come grouped by suite)."""

    def __init__(self, fields: Mapping[str, Any], env_factory: EnvFactory | None):
        self.fields, self.factory = fields, env_factory or _make_env
        self.override = _embodiment_override(fields["embodiment"])
        self.suite, self.env = None, None

    def get(self, suite: str):
        if suite != self.suite:
            self.close()
            f = self.fields
            extra = {"distractors": tuple(f["distractors"])} if "distractors" in f else {}
            self.env = self.factory(suite, seed=f["seed"], image_size=f["image_size"], cameras=f["cameras"],
                                    max_steps=f["max_steps"], embodiment=self.override, **extra)
            self.suite = suite
        return self.env

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
        self.suite, self.env = None, None


_WORKER: dict[str, Any] = {}  # per worker process: its env cache and settings


def _worker_init(fields: Mapping[str, Any], env_factory: EnvFactory | None, max_attempts: int) -> None:
    logging.basicConfig(level=logging.WARNING)
    _WORKER.update(cache=_EnvCache(fields, env_factory), fields=fields, max_attempts=max_attempts)


def _worker_job(job: tuple[str, int]) -> EpisodeResult:
    suite, i = job
    env = _WORKER["cache"].get(suite)
    return demo_episode(env, _WORKER["fields"], suite, i, _WORKER["max_attempts"])


def iter_episodes(fields: Mapping[str, Any], report: CollectReport, *, env_factory: EnvFactory | None = None,
                  max_attempts: int = MAX_ATTEMPTS, bar: tqdm | None = None, workers: int = 1,
                  mp_start: str = "spawn") -> Iterator[dict[str, Any]]:
    """Kept (successful) expert episodes of the whole mixture, suite by suite, in a fixed order.

    With ``workers > 1`` episodes are rolled out in that many processes (each with its own scene and
    renderer; ``spawn`` keeps GL contexts out of forks) and yielded in the same order, so the dataset
    is identical to a single-process one.
    """
    jobs = [(item["suite"], i) for item in fields["mixture"] for i in range(item["episodes"])]
    cache = None
    if workers > 1:
        results = _pooled(jobs, workers, mp_start, (dict(fields), env_factory, max_attempts))
    else:
        cache = _EnvCache(fields, env_factory)
        results = (demo_episode(cache.get(s), fields, s, i, max_attempts) for s, i in jobs)
    try:
        for (suite, _), res in zip(jobs, results):
            report.attempts += len(res.failures) + 1
            report.failures.update(res.failures)
            report.episodes += 1
            report.steps += len(res.episode["proprio"])
            if bar is not None:
                bar.update(1)
                bar.set_postfix(suite=suite, retries=report.retries, refresh=False)
            yield res.episode
    finally:
        if hasattr(results, "close"):
            results.close()  # a pooled generator shuts its pool down
        if cache is not None:
            cache.close()


def _pooled(jobs: list[tuple[str, int]], workers: int, mp_start: str, initargs: tuple,
            restarts: int = POOL_RESTARTS) -> Iterator[EpisodeResult]:
    """The jobs' results in order, rolled out by a pool of ``workers`` processes.

    Why not ``multiprocessing.Pool``: a worker killed by a signal (Mesa's software renderer
    segfaults now and then, docs/findings.md) loses its task there and ``imap`` waits for it forever
    (measured). ``ProcessPoolExecutor`` reports the dead worker instead; the unfinished jobs then run
    again in a new pool, which gives the same episodes (each job's seeds are fixed by (suite, i)),
    up to ``restarts`` times before the collection fails naming the cause."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    done = 0
    for attempt in range(restarts + 1):
        pool = ProcessPoolExecutor(workers, mp_context=mp.get_context(mp_start), initializer=_worker_init,
                                   initargs=initargs)
        try:
            futures = [pool.submit(_worker_job, job) for job in jobs[done:]]
            for f in futures:
                yield f.result()
                done += 1
            return
        except BrokenProcessPool as e:
            if attempt == restarts:
                raise RuntimeError(f"collection workers died {restarts + 1} times (the last at episode "
                                   f"{done} of {len(jobs)}: {e}); nothing was kept, rerun the command "
                                   "to collect again, or collect in one process with workers=1") from e
            log.warning("a collection worker died at episode %d of %d (%s): a new pool rolls out the "
                        "remaining %d episodes again", done, len(jobs), e, len(jobs) - done)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def collect(data_cfg: Any, *, image_size: int, cameras: list[str], max_steps: int, out: str | Path,
            progress: bool = True, env_factory: EnvFactory | None = None,
            max_attempts: int = MAX_ATTEMPTS, workers: int = 1, mp_start: str = "spawn") -> DemoDataset:
    """Collect the mixture into ``out`` (replacing whatever is there only once the new one is complete).

    ``workers`` processes roll out episodes in parallel; the result does not depend on their number.
    """
    fields = key_fields(data_cfg, image_size, cameras, max_steps)
    mixture = [SuiteCount(m["suite"], m["episodes"]) for m in fields["mixture"]]
    total = sum(sc.episodes for sc in mixture)
    meta = {k: v for k, v in fields.items() if k not in ("format_version", "image_size", "cameras")}
    meta["name"] = str(cfg_get(data_cfg, "name", "custom"))
    meta["split"] = asdict(DEFAULT_SPLIT)  # readable record; tasks_version already covers it
    report = CollectReport()
    t0 = time.perf_counter()
    bar = tqdm(total=total, desc=f"collect {meta['name']}", unit="ep",
               disable=None if progress else True, dynamic_ncols=True)  # None: only on a terminal
    try:
        with DatasetWriter(out, cameras=fields["cameras"], image_size=fields["image_size"], meta=meta,
                           tasks=mixture_tasks(mixture)) as writer:
            for ep in iter_episodes(fields, report, env_factory=env_factory, max_attempts=max_attempts,
                                    bar=bar, workers=workers, mp_start=mp_start):
                writer.add_episode(ep)
            report.seconds = time.perf_counter() - t0
            ds = writer.finalize(extra={"collection": {**report.as_dict(), "workers": workers}})
    except OSError as e:
        if not is_disk_full(e):
            raise
        # The writer removed its staging folder on the way out; this is the first error, reworded.
        raise disk_full(Path(out).parent, f"dataset {Path(out).name} ({report.episodes} episodes kept)",
                        "free space there or point data_root at a larger disk; the partial dataset "
                        "was removed") from e
    finally:
        bar.close()
    r = report.as_dict()
    log.info("collected %s: %d episodes, %d steps in %.1fs (%.2f ep/s, %.0f steps/s), %d retries %s",
             ds.path, r["episodes"], r["steps"], r["seconds"], r["episodes_per_s"], r["steps_per_s"],
             r["retries"], r["failures"] or "")
    return ds


def _reuse(path: Path, fields: Mapping[str, Any], quiet: bool) -> DemoDataset | None:
    """The complete dataset at ``path`` if its manifest matches ``fields``, else None."""
    try:
        ds = DemoDataset.open(path, expect=fields)
    except DatasetError as e:
        if not quiet:
            log.warning("rebuilding %s: %s", path, e)
        return None
    log.info("reusing dataset %s (%d episodes)", path, ds.n_episodes)
    return ds


def ensure_at(path: str | Path, data_cfg: Any, *, image_size: int, cameras: list[str], max_steps: int,
              progress: bool = True, env_factory: EnvFactory | None = None,
              workers: int = 1) -> DemoDataset:
    """The dataset at ``path`` for this config: reused if complete with a matching manifest, else
    (re)collected there. A stale or mismatching directory is rebuilt, never used.

    A complete dataset is reused without a lock (a read-only ``data_root`` works); a collection holds
    the dataset's lock, so that a second run of a sweep waits for it instead of collecting twice."""
    fields = key_fields(data_cfg, image_size, cameras, max_steps)
    path = Path(path)
    if path.exists():
        ds = _reuse(path, fields, quiet=True)
        if ds is not None:
            return ds
    with product_lock(path, log=log.info):
        # Staging dirs of this path are dead: whoever wrote them held this lock and lost it.
        for stale in path.parent.glob(f"{STAGING_PREFIX}{path.name}-*"):
            shutil.rmtree(stale, ignore_errors=True)
        if path.exists():
            ds = _reuse(path, fields, quiet=False)  # perhaps collected by the process we waited for
            if ds is not None:
                return ds
        return collect(data_cfg, image_size=image_size, cameras=cameras, max_steps=max_steps, out=path,
                       progress=progress, env_factory=env_factory, workers=workers)


def load_or_collect(data_cfg: Any, *, image_size: int, cameras: list[str], max_steps: int, root: str | Path,
                    progress: bool = True, env_factory: EnvFactory | None = None,
                    workers: int = 1) -> DemoDataset:
    """The dataset for this config under ``root`` (at ``dataset_dir(root, data_cfg, key)``), reused when
    its manifest matches and collected otherwise; see ``ensure_at``."""
    path = dataset_dir(root, data_cfg, dataset_key(data_cfg, image_size, cameras, max_steps))
    return ensure_at(path, data_cfg, image_size=image_size, cameras=cameras, max_steps=max_steps,
                     progress=progress, env_factory=env_factory, workers=workers)


def demo_max_steps(data_cfg: Any, tasks_cfg: Any) -> int:
    """The demos' time limit: the data option's own ``max_steps``, else ``tasks.max_steps``."""
    own = cfg_get(data_cfg, "max_steps")
    return int(own if own is not None else cfg_get(tasks_cfg, "max_steps"))
