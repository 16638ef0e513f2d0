"""Caption grammar over a scene record, and the matching that decides which images a caption fits.

Why matching: a caption such as "the red cube" is true of every image that shows a red cube, not
only of the image it was written for. The multi-positive loss (loss.py) counts all of them as
positives; ``matches`` decides that from the scene records alone, so no human labels are involved.

A scene record (one line of the corpus' scenes.jsonl) holds ``objects`` (color, shape, size, px =
visible pixels, cx/cy = image centroid), ``containers`` (kind, color, visible), ``drawer`` (or None).
A query is a list of entity filters (dicts with kind and optional color/shape/size) plus an optional
image-space relation between the first two filters.
"""

from __future__ import annotations

import numpy as np

MIN_PX = 6  # an object with fewer visible pixels is not captioned and not required by a query
RELATION_MARGIN = 4.0  # pixels between centroids for "left of" / "right of"

SINGLE_TEMPLATES = (
    "a {d}",
    "the {d}",
    "a photo of a {d}",
    "pick up the {d}",
    "grasp the {d}",
    "a {d} on the table",
    "{d}",
    "close up of the {d}",
    "move the {d}",
    "there is a {d}",
    "lift the {d}",
)
COLOR_ONLY_TEMPLATES = ("the {c} object", "something {c}", "a {c} thing", "the {c} one")
SHAPE_ONLY_TEMPLATES = ("a {s}", "the {s}", "a photo of a {s}", "pick up the {s}")


def visible_objects(scene: dict) -> list[int]:
    return [i for i, o in enumerate(scene["objects"]) if o["px"] >= MIN_PX]


def describe(obj: dict, level: str) -> tuple[str, dict]:
    """Noun phrase and filter for one object at a detail level: full | color_shape | shape | color."""
    if level == "full":
        return f"{obj['size']} {obj['color']} {obj['shape']}", {
            "kind": "object",
            "color": obj["color"],
            "shape": obj["shape"],
            "size": obj["size"],
        }
    if level == "shape":
        return obj["shape"], {"kind": "object", "shape": obj["shape"]}
    if level == "color":
        return obj["color"], {"kind": "object", "color": obj["color"]}
    return f"{obj['color']} {obj['shape']}", {"kind": "object", "color": obj["color"], "shape": obj["shape"]}


LEVELS = ("color_shape", "shape", "color", "full")
LEVEL_P = (0.6, 0.17, 0.08, 0.15)  # how often single-object captions name each detail level


def single_caption(
    scene: dict, target: int, rng: np.random.Generator, level_p: tuple[float, ...] = LEVEL_P
) -> tuple[str, dict]:
    """A phrase naming one object; mostly color + shape, sometimes shape, color or size alone."""
    obj = scene["objects"][target]
    level = rng.choice(LEVELS, p=np.asarray(level_p) / np.sum(level_p))
    d, filt = describe(obj, level)
    if level == "color":
        text = str(rng.choice(COLOR_ONLY_TEMPLATES)).format(c=d)
    elif level == "shape":
        text = str(rng.choice(SHAPE_ONLY_TEMPLATES)).format(s=d)
    else:
        text = str(rng.choice(SINGLE_TEMPLATES)).format(d=d)
    return text, {"filters": [filt], "relation": None, "target": target}


def list_caption(scene: dict, vis: list[int], rng: np.random.Generator) -> tuple[str, dict]:
    """All visible objects (at most 4, to fit the context), in random order."""
    parts, filters = [], []
    for i in rng.permutation(vis):
        d, f = describe(scene["objects"][i], "color_shape")
        if f in filters:  # two objects alike: the phrase is named once
            continue
        parts.append(f"a {d}")
        filters.append(f)
        if len(parts) == 4:
            break
    text = parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]
    return text, {"filters": filters, "relation": None, "target": -1}


def relation_caption(scene: dict, vis: list[int], rng: np.random.Generator) -> tuple[str, dict] | None:
    a, b = (int(i) for i in rng.choice(vis, size=2, replace=False))
    oa, ob = scene["objects"][a], scene["objects"][b]
    da, fa = describe(oa, "color_shape")
    db, fb = describe(ob, "color_shape")
    dx = oa["cx"] - ob["cx"]
    if abs(dx) < RELATION_MARGIN:
        return None
    side = "left" if dx < 0 else "right"
    text = str(rng.choice([f"the {da} {side} of the {db}", f"the {da} on the {side} of the {db}"]))
    return text, {"filters": [fa, fb], "relation": side, "target": a}


def container_caption(scene: dict, vis: list[int], rng: np.random.Generator) -> tuple[str, dict] | None:
    conts = [c for c in scene["containers"] if c["visible"]]
    drawer = scene.get("drawer")
    options = []
    if conts:
        options.append("container")
    if drawer and drawer["visible"]:
        options.append("drawer")
    if not options:
        return None
    if rng.choice(options) == "drawer":
        text = str(rng.choice(["a drawer", "the drawer", "open the drawer", "close the drawer"]))
        return text, {"filters": [{"kind": "drawer"}], "relation": None, "target": -1}
    c = conts[int(rng.integers(len(conts)))]
    cf = {"kind": "container", "ctype": c["kind"], "color": c["color"]}
    if vis and rng.random() < 0.6:
        o = scene["objects"][int(rng.choice(vis))]
        d, f = describe(o, "color_shape")
        prep = "on" if c["kind"] == "plate" else "in"
        text = f"put the {d} {prep} the {c['color']} {c['kind']}"
        return text, {"filters": [f, cf], "relation": None, "target": -1}
    return f"a {c['color']} {c['kind']}", {"filters": [cf], "relation": None, "target": -1}


def sample_caption(
    scene: dict,
    rng: np.random.Generator,
    focus: int = -1,
    p_single: float = 0.55,
    p_focus: float = 0.5,
    level_p: tuple[float, ...] = LEVEL_P,
) -> tuple[str, dict]:
    """One caption for a scene record. ``focus`` (an object index, e.g. the one a hard-negative twin
    changed) is named by a share ``p_focus`` of the single-object captions."""
    vis = visible_objects(scene)
    if not vis:
        out = container_caption(scene, vis, rng)
        if out:
            return out
        text = str(rng.choice(["an empty table", "a table", "nothing on the table"]))
        return text, {"filters": [{"kind": "empty"}], "relation": None, "target": -1}
    u = rng.random()
    if u < p_single:
        target = focus if focus in vis and rng.random() < p_focus else int(rng.choice(vis))
        return single_caption(scene, target, rng, level_p)
    u = (u - p_single) / (1 - p_single)
    out = None
    if u < 0.45:
        out = list_caption(scene, vis, rng)
    elif u < 0.8 and len(vis) >= 2:
        out = relation_caption(scene, vis, rng)
    elif u >= 0.8:
        out = container_caption(scene, vis, rng)
    return out if out else single_caption(scene, int(rng.choice(vis)), rng, level_p)


def _fits(entity: dict, filt: dict) -> bool:
    return all(entity.get(k) == v for k, v in filt.items())


def _candidates(scene: dict, filt: dict) -> list[int]:
    """Indices (objects) or [0] (containers / drawer present) of visible entities fitting a filter."""
    kind = filt["kind"]
    if kind == "object":
        o = {k: v for k, v in filt.items() if k != "kind"}
        return [i for i, ob in enumerate(scene["objects"]) if ob["px"] >= MIN_PX and _fits(ob, o)]
    if kind == "container":
        want = {"kind": filt["ctype"], "color": filt["color"]}
        return [i for i, c in enumerate(scene["containers"]) if c["visible"] and _fits(c, want)]
    if kind == "drawer":
        d = scene.get("drawer")
        return [0] if d and d["visible"] else []
    if kind == "empty":  # nothing captionable in view
        return [0] if entity_keys(scene) == {("e",)} else []
    raise ValueError(f"unknown filter kind {kind!r}")


def matches(scene: dict, query: dict) -> bool:
    """Whether the caption's query holds in a scene: every filter has a visible entity, and the
    relation (if any) holds for some pair of them."""
    cands = [_candidates(scene, f) for f in query["filters"]]
    if any(not c for c in cands):
        return False
    rel = query["relation"]
    if rel is None:
        return True
    objs = scene["objects"]
    for a in cands[0]:
        for b in cands[1]:
            if a == b:
                continue
            dx = objs[a]["cx"] - objs[b]["cx"]
            if (rel == "left" and dx <= -RELATION_MARGIN) or (rel == "right" and dx >= RELATION_MARGIN):
                return True
    return False


def filter_key(filt: dict) -> tuple:
    """A hashable key per filter; an image fits a filter iff the key is among its entity keys."""
    kind = filt["kind"]
    if kind == "object":
        return ("o", filt.get("color"), filt.get("shape"), filt.get("size"))
    if kind == "container":
        return ("k", filt["ctype"], filt["color"])
    if kind == "empty":
        return ("e",)
    return ("d",)


def entity_keys(scene: dict) -> set[tuple]:
    """Every filter key a scene's visible entities satisfy (cached on the record)."""
    keys = scene.get("_keys")
    if keys is None:
        keys = set()
        for o in scene["objects"]:
            if o["px"] >= MIN_PX:
                c, s, z = o["color"], o["shape"], o["size"]
                keys |= {("o", c, s, z), ("o", c, s, None), ("o", None, s, None), ("o", c, None, None)}
        keys |= {("k", c["kind"], c["color"]) for c in scene["containers"] if c["visible"]}
        if scene.get("drawer") and scene["drawer"]["visible"]:
            keys.add(("d",))
        if not keys:
            keys.add(("e",))
        scene["_keys"] = keys
    return keys


def positive_matrix(scenes: list[dict], queries: list[dict], own: list[int] | None = None) -> np.ndarray:
    """(n_images, n_captions) bool: caption j is true of image i. ``own[j]`` is the image caption j
    was written for; it is always a positive. Same result as ``matches`` on every pair."""
    qkeys = [[filter_key(f) for f in q["filters"]] for q in queries]
    vocab = {k: n for n, k in enumerate({k for ks in qkeys for k in ks})}
    has = np.zeros((len(scenes), max(len(vocab), 1)), dtype=bool)  # (n_images, n_keys)
    for i, s in enumerate(scenes):
        for k in entity_keys(s):
            if k in vocab:
                has[i, vocab[k]] = True
    pos = np.ones((len(scenes), len(queries)), dtype=bool)
    for j, (q, ks) in enumerate(zip(queries, qkeys)):
        if ks:
            pos[:, j] = has[:, [vocab[k] for k in ks]].all(1)
        if q["relation"] is not None:
            for i in np.flatnonzero(pos[:, j]):
                pos[i, j] = matches(scenes[i], q)
    if own is not None:
        pos[np.asarray(own), np.arange(len(queries))] = True
    return pos
