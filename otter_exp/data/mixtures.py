"""Data mixtures: a DataConfig resolved into per-suite episode counts, and the robot-unseen guard.

The paper's claim is tested on objects the robot data never showed, so a mixture is checked before
anything is collected: every task of every suite in it may show only robot-seen attributes (the
catalog Split) as target or distractor, unless ``data_cfg.include_unseen`` says otherwise. The
pretraining mixture is a robot dataset too and gets the same check.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from otter_exp.config import cfg_get
from otter_exp.envs.catalog import DEFAULT_SPLIT, Split
from otter_exp.envs.tasks import Task, get_suite

ObjectRow = tuple[str, str, str, "str | None"]  # (task, role, color, shape or container kind)


@dataclass(frozen=True)
class SuiteCount:
    suite: str
    episodes: int


@dataclass(frozen=True)
class Leak:
    """One robot-unseen attribute a suite would put into robot data."""

    suite: str
    task: str
    role: str  # target | distractor
    color: str
    shape: str | None

    def __str__(self) -> str:
        what = f"{self.color} {self.shape}" if self.shape else self.color
        return f"{self.suite}/{self.task}: {self.role} {what}"


class UnseenLeakError(ValueError):
    """A robot mixture contains robot-unseen attributes and the config does not allow them."""

    def __init__(self, name: str, leaks: list[Leak]):
        self.leaks = leaks
        shown = "\n".join(f"  {lk}" for lk in leaks[:20])
        more = f"\n  ... and {len(leaks) - 20} more" if len(leaks) > 20 else ""
        suites = sorted({lk.suite for lk in leaks})
        super().__init__(
            f"data mixture {name!r}: suites {suites} show robot-unseen attributes, which must stay out "
            f"of robot data (set data.include_unseen=true to allow it on purpose):\n{shown}{more}"
        )


def resolve(data_cfg: Any) -> list[SuiteCount]:
    """The mixture of a DataConfig (or DictConfig / dict) as validated ``SuiteCount``s, in config order.

    Checks structure only (names listed once, positive counts); ``check_suites`` checks the names.
    """
    name = cfg_get(data_cfg, "name", "?")
    mixture = cfg_get(data_cfg, "mixture") or []
    if len(mixture) == 0:
        raise ValueError(f"data mixture {name!r} is empty: list at least one {{suite, episodes}}")
    out: list[SuiteCount] = []
    for item in mixture:
        suite, episodes = cfg_get(item, "suite"), cfg_get(item, "episodes")
        if not isinstance(suite, str) or not suite:
            raise ValueError(f"data mixture {name!r}: entry {item!r} has no suite name")
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
            raise ValueError(f"data mixture {name!r}: suite {suite!r} needs episodes >= 1, got {episodes!r}")
        if any(sc.suite == suite for sc in out):
            raise ValueError(f"data mixture {name!r} lists suite {suite!r} twice; give it one count")
        out.append(SuiteCount(suite, int(episodes)))
    return out


def as_records(mixture: Iterable[SuiteCount]) -> list[dict[str, Any]]:
    """JSON form, as stored in a dataset manifest."""
    return [{"suite": sc.suite, "episodes": sc.episodes} for sc in mixture]


def task_objects(task: Task) -> list[ObjectRow]:
    """Everything a task can put in a scene, with its role: target, place, extra, distractor pools."""
    rows: list[ObjectRow] = []
    for role, obj in (("target", task.target), ("place", task.place)):
        if obj is not None:
            rows.append((task.name, role, obj[0], obj[1]))
    if task.extra is not None:
        rows.append((task.name, "extra", task.extra[0], task.extra[1]))
    rows += [(task.name, "distractor", c, s) for c, s in task.distractors]
    rows += [(task.name, "place distractor", c, s) for c, s in task.place_distractors]
    return rows


def suite_objects(names: Iterable[str], split: Split = DEFAULT_SPLIT) -> dict[str, list[ObjectRow]]:
    """``{suite: task_objects of each of its tasks}``; unknown suite names raise with the known ones."""
    return {n: [row for t in get_suite(n, split).tasks for row in task_objects(t)] for n in names}


def find_leaks(suite_objects: Mapping[str, Iterable[ObjectRow]], split: Split = DEFAULT_SPLIT) -> list[Leak]:
    """Robot-unseen attributes among ``{suite: [(task, role, color, shape), ...]}``.

    ``shape`` None stands for a container or fixture whose color alone matters.
    """
    leaks = []
    for suite, objects in suite_objects.items():
        for task, role, color, shape in objects:
            if not split.is_seen(color, shape):
                leaks.append(Leak(suite, task, role, color, shape))
    return leaks


def check_unseen(data_cfg: Any, suite_objects: Mapping[str, Iterable[ObjectRow]],
                 split: Split = DEFAULT_SPLIT) -> list[Leak]:
    """Raise UnseenLeakError if the mixture shows robot-unseen attributes and the config forbids it.

    Returns the leaks found (empty, or allowed by ``include_unseen``) so callers can log them.
    """
    leaks = find_leaks(suite_objects, split)
    if leaks and not bool(cfg_get(data_cfg, "include_unseen", False)):
        raise UnseenLeakError(str(cfg_get(data_cfg, "name", "?")), leaks)
    return leaks


def check_mixture(data_cfg: Any, split: Split = DEFAULT_SPLIT) -> list[SuiteCount]:
    """Resolve a DataConfig and guard it: known suites, and no robot-unseen attribute unless allowed.

    Call this before collecting anything; it is cheap (suites are plain data).
    """
    mixture = resolve(data_cfg)
    check_unseen(data_cfg, suite_objects([sc.suite for sc in mixture], split), split)
    return mixture


def mixture_tasks(mixture: Iterable[SuiteCount], split: Split = DEFAULT_SPLIT) -> list[str]:
    """Task names of every suite of a mixture, in order, each once: a stable task-id vocabulary."""
    names = [t.name for sc in mixture for t in get_suite(sc.suite, split).tasks]
    return list(dict.fromkeys(names))
