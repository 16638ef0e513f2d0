"""Tasks and named suites, as data derived from a catalog.Split.

A Task fixes the primitive, what to act on, where to put it, which distractors may appear and
how the instruction may be phrased; layouts (positions, sizes, which distractors) are drawn per
episode. Suites are generated deterministically from a Split, so drawing another split
(``get_suite(name, split=Split(...))``) re-derives every suite without touching code.

Suites (the paper's real-task table, in miniature)::

    pnp_train     10 pick-and-place tasks, robot-seen colors and shapes only
    pnp_unseen     7 targets with an unseen color (3), an unseen shape (2) or both (2), seen distractors
    pnp_combo     held-out combinations of seen attributes (the weaker unseen suite)
    poke_train / poke_unseen, pour_train / pour_unseen, drawer_train / drawer_unseen
    pretrain_mix  many more seen-only tasks, half of them on the second embodiment ("alt" camera)

Robot-unseen attributes (colors, shapes and held-out combos) never appear in a *_train suite or in
pretrain_mix, as targets, places, distractors or extras; ``check_suite`` enforces it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

from otter_exp.envs import catalog
from otter_exp.envs.catalog import DEFAULT_SPLIT, Split

PRIMITIVES = ("pnp", "poke", "pour", "drawer")
Obj = tuple[str, str]  # (color, shape) or (color, container kind)


@dataclass(frozen=True)
class Task:
    """One task. ``target``/``place`` are (color, shape-or-kind); drawer tasks use ``goal`` instead.

    ``extra`` (drawer only) is an object (color, shape) and where it sits: "on_top" of the cabinet or
    "inside" the drawer; it is named in the instruction. ``distractors`` / ``place_distractors`` are
    the pools that per-episode layouts draw from.
    """

    name: str
    primitive: str
    phrasings: tuple[str, ...]
    target: Obj | None = None
    place: Obj | None = None
    goal: str = ""
    extra: tuple[str, str, str] | None = None
    distractors: tuple[Obj, ...] = ()
    place_distractors: tuple[Obj, ...] = ()
    num_distractors: tuple[int, int] = (2, 3)
    sizes: tuple[str, ...] = tuple(catalog.SIZES)
    embodiment: str = "default"

    def __post_init__(self):
        catalog.check_name(self.primitive, PRIMITIVES, "primitive")
        if not self.phrasings:
            raise ValueError(f"task {self.name!r} has no instruction phrasings")
        if self.primitive in ("pnp", "poke", "pour") and self.target is None:
            raise ValueError(f"{self.primitive} task {self.name!r} needs a target")
        if self.primitive in ("pnp", "pour") and self.place is None:
            raise ValueError(f"{self.primitive} task {self.name!r} needs a place")
        if self.primitive == "drawer" and self.goal not in ("open", "close"):
            raise ValueError(f"drawer task {self.name!r}: goal must be 'open' or 'close', got {self.goal!r}")

    def attributes(self) -> list[Obj]:
        """Every (color, shape/kind) this task can put in a scene."""
        out = [o for o in (self.target, self.place) if o is not None]
        if self.extra is not None:
            out.append(self.extra[:2])
        return out + list(self.distractors) + list(self.place_distractors)


@dataclass(frozen=True)
class Suite:
    name: str
    tasks: tuple[Task, ...]
    role: str  # "train" (robot data), "unseen", "combo" (evaluation only) or "pretrain"
    description: str = ""
    split: Split = field(default=DEFAULT_SPLIT, repr=False)

    def __len__(self) -> int:
        return len(self.tasks)

    def task(self, index: int) -> Task:
        if not 0 <= index < len(self.tasks):
            raise IndexError(
                f"suite {self.name!r} has {len(self.tasks)} tasks; index {index} is out of range"
            )
        return self.tasks[index]


# ---------------------------------------------------------------------------------------- phrasing
def _phrase(primitive: str, target: Obj | None, place: Obj | None, goal: str = "", extra=None) -> tuple:
    t = f"{target[0]} {target[1]}" if target else ""
    p = f"{place[0]} {place[1]}" if place else ""
    if primitive == "pnp":
        prep = "on" if place[1] == "plate" else "in"
        return (
            f"put the {t} {prep} the {p}",
            f"place the {t} {'onto' if prep == 'on' else 'into'} the {p}",
            f"pick up the {t} and put it {prep} the {p}",
            f"move the {t} to the {p}",
        )
    if primitive == "poke":
        return (f"poke the {t}", f"touch the {t} with the gripper", f"press down on the {t}", f"tap the {t}")
    if primitive == "pour":
        return (
            f"pour from the {t} into the {p}",
            f"pour the {t} into the {p}",
            f"empty the {t} into the {p}",
        )
    if extra is not None:
        where = "on top" if extra[2] == "on_top" else "inside"
        x = f"with the {extra[0]} {extra[1]} {where}"
        if goal == "open":
            return (f"open the drawer {x}", f"pull open the drawer {x}")
        return (f"close the drawer {x}", f"push the drawer {x} closed")
    if goal == "open":
        return ("open the drawer", "pull the drawer open", "pull out the drawer")
    return ("close the drawer", "push the drawer closed", "shut the drawer")


def _task(primitive, target=None, place=None, goal="", extra=None, embodiment="default", **kw) -> Task:
    parts = [primitive]
    if target:
        parts.append("_".join(target))
    if place:
        parts.append("to_" + "_".join(place))
    if goal:
        parts.append(goal)
    if extra:
        parts.append("with_" + "_".join(extra))
    if embodiment != "default":
        parts.append(embodiment)
    return Task(
        name="-".join(parts),
        primitive=primitive,
        phrasings=_phrase(primitive, target, place, goal, extra),
        target=target,
        place=place,
        goal=goal,
        extra=extra,
        embodiment=embodiment,
        **kw,
    )


# ---------------------------------------------------------------------------------------- pools
def seen_objects(split: Split) -> list[Obj]:
    """Every (color, shape) that robot data may show, in a fixed order."""
    return [(c, s) for s in split.seen_shapes for c in split.seen_colors if split.is_seen(c, s)]


def _interleave(split: Split, n: int, offset: int = 0) -> list[Obj]:
    """n distinct seen objects that cycle through colors and shapes together (diverse, deterministic)."""
    objs = seen_objects(split)
    nc = len(split.seen_colors)
    out: list[Obj] = []
    for k in itertools.count(offset):
        c = split.seen_colors[k % nc]
        s = split.seen_shapes[(k + k // nc) % len(split.seen_shapes)]
        if (c, s) in objs and (c, s) not in out:
            out.append((c, s))
        if len(out) == n or k > offset + 10 * len(objs):
            break
    return out


def _place_colors(split: Split) -> list[str]:
    return list(catalog.CONTAINER_COLORS) + list(split.seen_colors)


def _places(split: Split, kinds=("bowl", "plate")) -> list[Obj]:
    return [(c, k) for k in kinds for c in _place_colors(split)]


def _pnp(split: Split, targets: list[Obj], embodiment="default") -> list[Task]:
    places = _places(split)
    ncc = len(catalog.CONTAINER_COLORS)
    tasks = []
    for i, t in enumerate(targets):
        place = places[(i % ncc) + (len(_place_colors(split)) if i % 2 else 0)]  # alternate bowl / plate
        pool = tuple(o for o in seen_objects(split) if o != t)
        pdis = tuple(p for p in places if p != place)
        tasks.append(_task("pnp", t, place, distractors=pool, place_distractors=pdis, embodiment=embodiment))
    return tasks


def _unseen_targets(split: Split, n_color: int, n_shape: int, n_both: int) -> list[Obj]:
    uc, us = split.unseen_colors, split.unseen_shapes
    if not uc or not us:
        raise ValueError("the split leaves no robot-unseen color or shape; unseen suites need both")
    sc, ss = split.seen_colors, split.seen_shapes
    out = [(uc[i % len(uc)], ss[i % len(ss)]) for i in range(n_color)]
    out += [(sc[(2 * i + 1) % len(sc)], us[i % len(us)]) for i in range(n_shape)]
    out += [(uc[(i + n_color) % len(uc)], us[(i + 1) % len(us)]) for i in range(n_both)]
    return out


# ---------------------------------------------------------------------------------------- suites
def _build(name: str, split: Split) -> Suite:
    seen = tuple(seen_objects(split))
    if name == "pnp_train":
        return Suite(
            name, tuple(_pnp(split, _interleave(split, 10))), "train", "10 in-distribution pnp", split
        )
    if name == "pnp_unseen":
        return Suite(
            name,
            tuple(_pnp(split, _unseen_targets(split, 3, 2, 2))),
            "unseen",
            "7 pnp targets with unseen color / shape / both",
            split,
        )
    if name == "pnp_combo":
        if not split.held_out_combos:
            raise ValueError("the split holds out no combinations; pnp_combo is empty")
        return Suite(
            name,
            tuple(_pnp(split, list(split.held_out_combos))),
            "combo",
            "held-out combinations of seen attributes",
            split,
        )
    if name in ("poke_train", "poke_unseen"):
        targets = _interleave(split, 4, offset=3) if name == "poke_train" else _unseen_targets(split, 2, 1, 1)
        tasks = tuple(_task("poke", t, distractors=tuple(o for o in seen if o != t)) for t in targets)
        return Suite(name, tasks, "train" if name == "poke_train" else "unseen", "poke the target", split)
    if name in ("pour_train", "pour_unseen"):
        cc = _place_colors(split)
        if name == "pour_train":
            pairs = [
                (cc[len(catalog.CONTAINER_COLORS) + i], cc[i % len(catalog.CONTAINER_COLORS)])
                for i in range(3)
            ]
        else:
            uc = split.unseen_colors
            pairs = [
                (uc[0], cc[0]),
                (uc[1 % len(uc)], cc[1]),
                (cc[len(catalog.CONTAINER_COLORS)], uc[2 % len(uc)]),
            ]
        tasks = []
        for cup, bowl in pairs:
            cups = tuple((c, "cup") for c in cc if c not in (cup, bowl))
            bowls = tuple((c, "bowl") for c in cc if c not in (cup, bowl))
            tasks.append(
                _task("pour", (cup, "cup"), (bowl, "bowl"), distractors=seen, place_distractors=cups + bowls)
            )
        return Suite(
            name,
            tuple(tasks),
            "train" if name == "pour_train" else "unseen",
            "pour balls from the cup into the bowl",
            split,
        )
    if name == "drawer_train":
        tasks = tuple(_task("drawer", goal=g, distractors=seen) for g in ("open", "close"))
        return Suite(name, tasks, "train", "open / close the drawer", split)
    if name == "drawer_unseen":
        ut = _unseen_targets(split, 1, 1, 2)
        wheres = ("on_top", "inside", "on_top", "inside")
        goals = ("open", "close", "close", "open")
        tasks = tuple(
            _task("drawer", goal=g, extra=(t[0], t[1], w), distractors=seen)
            for t, w, g in zip(ut, wheres, goals)
        )
        return Suite(name, tasks, "unseen", "drawer with an unseen object on top or inside", split)
    if name == "pretrain_mix":
        tasks: list[Task] = []
        objs = list(seen)
        for emb in ("default", "alt"):
            tasks += _pnp(split, objs, embodiment=emb)
        tasks += [_task("poke", t, distractors=tuple(o for o in seen if o != t)) for t in objs[::2]]
        cc = _place_colors(split)
        for i in range(4):
            cup, bowl = cc[(i + 3) % len(cc)], cc[i % len(cc)]
            rest = [c for c in cc if c not in (cup, bowl)]
            tasks.append(
                _task(
                    "pour",
                    (cup, "cup"),
                    (bowl, "bowl"),
                    distractors=seen,
                    place_distractors=tuple((c, "cup") for c in rest) + tuple((c, "bowl") for c in rest),
                )
            )
        for emb in ("default", "alt"):
            tasks += [_task("drawer", goal=g, distractors=seen, embodiment=emb) for g in ("open", "close")]
        return Suite(
            name, tuple(tasks), "pretrain", "Open-X analog: more seen-only tasks, two embodiments", split
        )
    raise KeyError(f"unknown suite {name!r}; known suites: {', '.join(SUITE_NAMES)}")


SUITE_NAMES = (
    "pnp_train", "pnp_unseen", "pnp_combo",
    "poke_train", "poke_unseen",
    "pour_train", "pour_unseen",
    "drawer_train", "drawer_unseen",
    "pretrain_mix",
)  # fmt: skip

_CACHE: dict[tuple[str, Split], Suite] = {}


def list_suites() -> list[str]:
    return list(SUITE_NAMES)


def get_suite(name: str, split: Split = DEFAULT_SPLIT) -> Suite:
    """The named suite under ``split`` (built once, then cached). Unknown names list the known ones."""
    if name not in SUITE_NAMES:
        raise KeyError(f"unknown suite {name!r}; known suites: {', '.join(SUITE_NAMES)}")
    key = (name, split)
    if key not in _CACHE:
        split.validate()
        suite = _build(name, split)
        check_suite(suite)
        _CACHE[key] = suite
    return _CACHE[key]


def check_suite(suite: Suite) -> None:
    """Raise if a robot-data suite (train / pretrain) could show a robot-unseen attribute anywhere,
    or if an unseen suite's distractors are not robot-seen."""
    split = suite.split
    for task in suite.tasks:
        if suite.role in ("train", "pretrain"):
            for color, shape in task.attributes():
                if not split.is_seen(color, shape):
                    raise ValueError(
                        f"suite {suite.name!r} task {task.name!r} shows robot-unseen {color} {shape}"
                    )
        for color, shape in task.distractors:
            if not split.is_seen(color, shape):
                raise ValueError(
                    f"suite {suite.name!r} task {task.name!r}: distractor {color} {shape} is unseen"
                )
        if suite.role in ("unseen", "combo") and task.target is not None and task.primitive != "pour":
            if split.is_seen(*task.target):
                raise ValueError(
                    f"suite {suite.name!r} task {task.name!r}: target {task.target} is robot-seen"
                )
