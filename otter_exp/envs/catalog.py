"""The object catalog and the robot-seen / robot-unseen split, as plain data.

Everything that names an object (scenes, tasks, instructions, the encoder's pretraining corpus)
reads it from here, so a user can draw another split without touching code.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# Named colors, RGBA in [0, 1]. Chosen to stay distinguishable under the default lighting.
COLORS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.10, 0.10, 1.0),
    "green": (0.10, 0.70, 0.15, 1.0),
    "blue": (0.10, 0.25, 0.90, 1.0),
    "yellow": (0.95, 0.85, 0.10, 1.0),
    "purple": (0.55, 0.15, 0.75, 1.0),
    "orange": (0.98, 0.50, 0.05, 1.0),
    "pink": (0.98, 0.45, 0.70, 1.0),
    "cyan": (0.10, 0.85, 0.90, 1.0),
    "brown": (0.50, 0.30, 0.12, 1.0),
    "white": (0.95, 0.95, 0.95, 1.0),
}

# Container colors are a separate vocabulary so that no object color leaks into robot data
# through a bowl of that color.
CONTAINER_COLORS: dict[str, tuple[float, float, float, float]] = {
    "black": (0.08, 0.08, 0.08, 1.0),
    "gray": (0.50, 0.50, 0.50, 1.0),
    "tan": (0.80, 0.68, 0.50, 1.0),
}

# Graspable shapes: MuJoCo geom type and a size multiplier per axis (scaled by SIZES).
SHAPES: dict[str, dict] = {
    "cube": {"geom": "box", "size": (1.0, 1.0, 1.0)},
    "sphere": {"geom": "sphere", "size": (1.0,)},
    "cylinder": {"geom": "cylinder", "size": (1.0, 1.0)},
    "capsule": {"geom": "capsule", "size": (0.75, 0.75)},
    "block": {"geom": "box", "size": (1.6, 0.8, 0.8)},
    "ellipsoid": {"geom": "ellipsoid", "size": (1.4, 0.9, 0.9)},
}

# Half-extent scale in metres.
SIZES: dict[str, float] = {"small": 0.018, "medium": 0.024, "large": 0.030}

# Receptacles (places) and manipulable fixtures. Containers are colored too.
CONTAINERS: dict[str, dict] = {
    "bowl": {"radius": 0.065, "height": 0.03},
    "plate": {"radius": 0.07, "height": 0.008},
    "cup": {"radius": 0.028, "height": 0.07},
}
FIXTURES: tuple[str, ...] = ("drawer",)


@dataclass(frozen=True)
class Split:
    """Which attributes appear in robot data. The rest appear only in encoder pretraining."""

    seen_colors: tuple[str, ...] = ("red", "green", "blue", "yellow", "purple", "orange")
    seen_shapes: tuple[str, ...] = ("cube", "sphere", "cylinder", "capsule")
    # Combinations of seen attributes that are kept out of robot data (the weaker unseen suite).
    held_out_combos: tuple[tuple[str, str], ...] = (
        ("red", "sphere"),
        ("blue", "capsule"),
        ("green", "cube"),
        ("orange", "cylinder"),
    )
    extra: dict = field(default_factory=dict, compare=False, hash=False)

    @property
    def unseen_colors(self) -> tuple[str, ...]:
        return tuple(c for c in COLORS if c not in self.seen_colors)

    @property
    def unseen_shapes(self) -> tuple[str, ...]:
        return tuple(s for s in SHAPES if s not in self.seen_shapes)

    def is_seen(self, color: str, shape: str | None = None) -> bool:
        """Whether robot data may show this color (and shape): seen attributes, not a held-out combo."""
        if color not in self.seen_colors and color not in CONTAINER_COLORS:
            return False
        if shape is None or shape in CONTAINERS:
            return True
        return shape in self.seen_shapes and (color, shape) not in self.held_out_combos

    def validate(self) -> None:
        for c in self.seen_colors:
            check_name(c, COLORS, "color")
        for s in self.seen_shapes:
            check_name(s, SHAPES, "shape")
        for c, s in self.held_out_combos:
            check_name(c, COLORS, "color")
            check_name(s, SHAPES, "shape")


DEFAULT_SPLIT = Split()


def check_name(name: str, table: dict | tuple, kind: str) -> str:
    """Return name if known, else raise with the list of known names."""
    if name not in table:
        known = ", ".join(sorted(table))
        raise KeyError(f"unknown {kind} {name!r}; known {kind}s: {known}")
    return name


# ----------------------------------------------------------------------------------------------
# Scene specs: what to put where. Plain data; TabletopScene.place consumes them.


def shape_half_extents(shape: str, size: str | float) -> tuple[float, float, float]:
    """Axis-aligned half extents (x, y, z) of an upright object of this shape and size, in metres.

    Layouts use them for collision-free placement, experts for grasp widths and heights.
    """
    check_name(shape, SHAPES, "shape")
    s = size_value(size)
    geom, mult = SHAPES[shape]["geom"], SHAPES[shape]["size"]
    if geom == "box" or geom == "ellipsoid":
        return (mult[0] * s, mult[1] * s, mult[2] * s)
    if geom == "sphere":
        return (mult[0] * s,) * 3
    if geom == "cylinder":
        return (mult[0] * s, mult[0] * s, mult[1] * s)
    if geom == "capsule":  # upright: radius + half-length along z
        return (mult[0] * s, mult[0] * s, (mult[0] + mult[1]) * s)
    raise ValueError(f"no extent rule for geom type {geom!r}")


def size_value(size: str | float) -> float:
    """A size name from SIZES or a float scale in metres -> the scale."""
    if isinstance(size, str):
        return SIZES[check_name(size, SIZES, "size")]
    s = float(size)
    if not 0.005 <= s <= 0.05:
        raise ValueError(f"object size scale {s} m outside [0.005, 0.05]")
    return s


@dataclass(frozen=True)
class ObjectSpec:
    """One graspable object: a catalog color and shape, a size name (or scale), table xy, yaw (rad),
    and the height ``z`` of the surface it rests on (0 = the table; a drawer floor, a cabinet top)."""

    color: str
    shape: str
    size: str | float = "medium"
    xy: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0
    z: float = 0.0

    def __post_init__(self):
        check_name(self.color, COLORS, "color")
        check_name(self.shape, SHAPES, "shape")
        size_value(self.size)

    @property
    def name(self) -> str:
        return f"{self.color} {self.shape}"


@dataclass(frozen=True)
class ContainerSpec:
    """A bowl, plate or cup. Colors come from COLORS or CONTAINER_COLORS."""

    kind: str
    color: str
    xy: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        check_name(self.kind, CONTAINERS, "container")
        check_name(self.color, {**COLORS, **CONTAINER_COLORS}, "container color")

    @property
    def name(self) -> str:
        return f"{self.color} {self.kind}"


@dataclass(frozen=True)
class DrawerSpec:
    """The drawer cabinet: front face at table xy, facing +x (the primary camera), opening in [0, 1]."""

    xy: tuple[float, float] = (0.0, 0.2)
    opening: float = 0.0

    def __post_init__(self):
        if not 0.0 <= self.opening <= 1.0:
            raise ValueError(f"drawer opening {self.opening} outside [0, 1]")
