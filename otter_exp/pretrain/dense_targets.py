"""Per-patch targets of the dense objective, built from a batch's segmentation and scene records.

Why from the segmentation: web-scale CLIP learns which patch shows what implicitly, from billions of
captions; a corpus of 10^5 renders does not teach that (X_attn pointing stayed at the untrained
level), but the renderer knows exactly which pixels show each entity. These targets name, per
patch, the entity texts covering it ("the red cube", "the black bowl", "the drawer", "the gripper",
"the table"), and, per instruction token, the patches Eq. 4 should select.

Entities and their segmentation codes (corpus.py): object i -> i, container j -> CONTAINER_SEG + j,
drawer cabinet -> DRAWER_SEG, gripper -> GRIPPER_SEG, table and everything else -> -1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from otter_exp.envs import catalog
from otter_exp.envs.tasks import _phrase
from otter_exp.pretrain.captions import MIN_PX
from otter_exp.pretrain.corpus import CONTAINER_SEG, DRAWER_SEG, GRIPPER_SEG

TABLE = "the table"  # the background entity: every pixel no entity covers
HIT_COVERAGE = 0.125  # a patch is "on" an entity if it covers >= 1/8 of it (or it is its best patch)
POKE_EXTRA = ("pick up the {t}", "grasp the {t}", "lift the {t}")  # instructions with no place
SHAPE_TEXTS = tuple(f"the {s}" for s in catalog.SHAPES)  # the shape term's classes
# (colour, shape) classes of the word shape term: index colour * len(SHAPES) + shape
COMBOS = tuple((c, s) for c in catalog.COLORS for s in catalog.SHAPES)
SHAPE_MIN_COVER = 0.25  # a patch enters the shape term when objects cover at least this much of it
OFFSET_MIN_COVER = 1 / 16  # a patch enters the offset term when an object or container covers >= 4 px of 64
OFFSET_CLAMP = 3.0  # offsets (patch units) are clipped here: close views show objects many patches wide
CENTRE_ROLES = ("obj_shape", "eot", "cont_kind")  # tokens naming one entity, whose centre Eq. 4 should find


def scene_entities(rec: dict) -> list[tuple[int, str, str]]:
    """(segmentation code, text, kind) of every entity in view; kind is object|container|drawer|gripper."""
    out = [
        (i, f"the {o['color']} {o['shape']}", "object")
        for i, o in enumerate(rec["objects"])
        if o["px"] >= MIN_PX
    ]
    out += [
        (CONTAINER_SEG + j, f"the {c['color']} {c['kind']}", "container")
        for j, c in enumerate(rec.get("containers", []))
        if c.get("visible") and c.get("px", 0) >= MIN_PX
    ]
    d = rec.get("drawer")
    if d and d.get("visible") and d.get("px", 0) >= MIN_PX:
        out.append((DRAWER_SEG, "the drawer", "drawer"))
    g = rec.get("gripper")
    if g and g.get("px", 0) >= MIN_PX:
        out.append((GRIPPER_SEG, "the gripper", "gripper"))
    return out


def coverage(seg: np.ndarray, codes: list[int], grid: int) -> np.ndarray:
    """seg (H, W) codes -> (grid * grid, len(codes)) fraction of each patch each code covers."""
    h, w = seg.shape
    onehot = seg[..., None] == np.asarray(codes, dtype=seg.dtype)[None, None]  # (H, W, E)
    cov = onehot.reshape(grid, h // grid, grid, w // grid, len(codes)).mean(axis=(1, 3))  # (g, g, E)
    return cov.reshape(grid * grid, len(codes)).astype(np.float32)


def centroids(seg: np.ndarray, codes: list[int], grid: int) -> np.ndarray:
    """seg (H, W) -> (len(codes), 2) pixel centroid (x, y) of each code in patch units (a patch's
    centre lies at col + 0.5, row + 0.5); NaN for a code with no pixel."""
    p = seg.shape[1] / grid
    out = np.full((len(codes), 2), np.nan, dtype=np.float32)
    for k, code in enumerate(codes):
        ys, xs = np.nonzero(seg == code)
        if len(xs):
            out[k] = ((xs.mean() + 0.5) / p, (ys.mean() + 0.5) / p)
    return out


def patch_offsets(cov: np.ndarray, cents: np.ndarray, grid: int) -> tuple[np.ndarray, np.ndarray]:
    """cov (N, E) coverage and cents (E, 2) centroids (patch units) of the position-bearing entities ->
    (N, 2) offset from each patch's centre to the centroid of the entity covering most of it (x, y,
    clipped to +-OFFSET_CLAMP) and (N,) float weight (1 where that entity covers >= OFFSET_MIN_COVER).

    Why: Eq. 4 pools f_v + PE with a softmax over patches; if each patch's feature also carries where
    its object's centre lies relative to the patch, the pooled token carries the centre below patch size
    whatever the softmax's spread over the patches an object straddles (the PE gives the patch)."""
    n = grid * grid
    off, w = np.zeros((n, 2), dtype=np.float32), np.zeros(n, dtype=np.float32)
    if cov.shape[1] == 0:
        return off, w
    rows, cols = np.divmod(np.arange(n), grid)
    centre = np.stack([cols + 0.5, rows + 0.5], axis=1)  # (N, 2) x, y
    best = cov.argmax(axis=1)  # (N,)
    keep = cov[np.arange(n), best] >= OFFSET_MIN_COVER
    keep &= ~np.isnan(cents[best, 0])
    off[keep] = np.clip(cents[best[keep]] - centre[keep], -OFFSET_CLAMP, OFFSET_CLAMP)
    w[keep] = 1.0
    return off, w


def on_patches(cov: np.ndarray) -> np.ndarray:
    """(N,) coverage of one entity -> (N,) bool: the patches that count as showing it."""
    on = cov >= HIT_COVERAGE
    on[int(cov.argmax())] = True
    return on


def _find(words: list[str], phrase: list[str], start: int = 0) -> int:
    """Index of the first occurrence of ``phrase`` in ``words`` at or after ``start``; -1 if none."""
    for i in range(start, len(words) - len(phrase) + 1):
        if words[i : i + len(phrase)] == phrase:
            return i
    return -1


def instruction(rec: dict, rng: np.random.Generator, target: int | None = None) -> tuple[str, dict] | None:
    """A real instruction template naming a visible object (and a visible container when there is
    one), with the role of each word: {"object": object index, "container": j or -1}.

    Why the world's own phrasings (envs.tasks._phrase): Eq. 4 selects patches with per-token
    features of exactly these sentences, so the dense objective trains those tokens."""
    vis = [i for i, o in enumerate(rec["objects"]) if o["px"] >= MIN_PX]
    if not vis:
        return None
    i = target if target in vis else int(rng.choice(vis))
    o = rec["objects"][i]
    conts = [
        j for j, c in enumerate(rec.get("containers", [])) if c.get("visible") and c.get("px", 0) >= MIN_PX
    ]
    obj = (o["color"], o["shape"])
    if conts:
        j = int(rng.choice(conts))
        c = rec["containers"][j]
        texts = _phrase("pnp", obj, (c["color"], c["kind"]))
    else:
        j = -1
        texts = _phrase("poke", obj, None) + tuple(t.format(t=f"{obj[0]} {obj[1]}") for t in POKE_EXTRA)
    return str(rng.choice(texts)), {"object": i, "container": j}


def token_roles(words: list[str], rec: dict, roles: dict) -> dict[str, int]:
    """Token positions (SOT = 0, word w at w + 1, EOT after the last word) of the object's color and
    shape words, the container's color and kind words, the gripper word and EOT; -1 if absent."""
    o = rec["objects"][roles["object"]]
    a = _find(words, [o["color"], o["shape"]])
    out = {"obj_color": a + 1 if a >= 0 else -1, "obj_shape": a + 2 if a >= 0 else -1}
    out["cont_color"] = out["cont_kind"] = -1
    if roles["container"] >= 0:
        c = rec["containers"][roles["container"]]
        b = _find(words, [c["color"], c["kind"]], max(a + 2, 0))
        if b >= 0:
            out["cont_color"], out["cont_kind"] = b + 1, b + 2
    g = _find(words, ["gripper"])
    out["gripper"] = g + 1 if g >= 0 else -1
    out["eot"] = len(words) + 1
    return out


@dataclass
class DenseTargets:
    """What the dense loss needs for one batch (C entity texts, M entity queries, T token queries).

    texts: C entity texts, ``texts[0]`` is TABLE; cover (B, N, C) float: fraction of each patch that
    each text covers (the rows need not sum to 1: uncaptioned specks are ignored);
    ent_image / ent_text (M,) long and ent_on (M, N) bool: each entity in view and its patches;
    instructions: B strings (an image with no visible object gets TABLE); tok_image / tok_pos (T,)
    long and tok_on (T, N) bool: the patches a token of an instruction should select;
    shape_cover (B, N, S) float: fraction of each patch covered by objects of each SHAPE_TEXTS shape;
    offset (B, N, 2) / offset_w (B, N): each patch's offset to the centroid of the object or container
    covering most of it (patch units, ``patch_offsets``); tok_centre (T, 2): the centroid of the one
    entity a token names (CENTRE_ROLES; NaN for the colour words, which name every object of a colour);
    tok_twin (T,) bool: the token names one object (shape word, EOT) and another object of its colour is
    in view, so only shape can tell the two apart (the same-colour layouts the policy fails most);
    combo_cover (B, N, K) float: fraction of each patch covered by objects of each COMBOS (colour,
    shape); tok_combo (T,) long: the COMBOS index of the object a shape word or EOT names, -1 for the
    other tokens."""

    texts: list[str]
    cover: torch.Tensor
    ent_image: torch.Tensor
    ent_text: torch.Tensor
    ent_on: torch.Tensor
    instructions: list[str]
    tok_image: torch.Tensor
    tok_pos: torch.Tensor
    tok_on: torch.Tensor
    shape_cover: torch.Tensor
    offset: torch.Tensor | None = None
    offset_w: torch.Tensor | None = None
    tok_centre: torch.Tensor | None = None
    tok_twin: torch.Tensor | None = None
    combo_cover: torch.Tensor | None = None
    tok_combo: torch.Tensor | None = None


def build_targets(
    segs: np.ndarray,
    recs: list[dict],
    grid: int,
    rng: np.random.Generator,
    words=lambda t: t.lower().split(),
    focus: list[int] | None = None,
) -> DenseTargets:
    """segs (B, H, W) codes and their scene records -> DenseTargets. ``focus[b]`` (e.g. the object a
    twin changed) is the instruction's target when visible; ``words`` splits text like the tokenizer.

    Which patches a token should select: the object's color word (it cannot yet know the shape,
    the text tower is causal) all objects of that color; the shape word, EOT and everything
    after, the named object; the container's color word the containers of that color; its kind
    word the container; "gripper" the gripper."""
    if segs.ndim != 3 or len(segs) != len(recs):
        raise ValueError(f"segs {segs.shape} must be (B, H, W) with one record per image ({len(recs)})")
    if segs.shape[1] % grid or segs.shape[2] % grid:
        raise ValueError(f"image {segs.shape[1:]} is not divisible into a {grid} x {grid} grid")
    texts, index = [TABLE], {TABLE: 0}
    n = grid * grid
    covers, ent_image, ent_text, ent_on = [], [], [], []
    shape_cover = np.zeros((len(recs), n, len(SHAPE_TEXTS)), dtype=np.float32)  # (B, N, S)
    shapes = list(catalog.SHAPES)
    combo_cover = np.zeros((len(recs), n, len(COMBOS)), dtype=np.float32)  # (B, N, K)
    combo = {k: i for i, k in enumerate(COMBOS)}
    instructions, tok_image, tok_pos, tok_on, tok_centre, tok_twin, tok_combo = [], [], [], [], [], [], []
    offset = np.zeros((len(recs), n, 2), dtype=np.float32)  # (B, N, 2)
    offset_w = np.zeros((len(recs), n), dtype=np.float32)  # (B, N)
    for b, (seg, rec) in enumerate(zip(segs, recs)):
        ents = scene_entities(rec)
        cov = coverage(seg, [-1] + [code for code, _, _ in ents], grid)  # (N, 1 + E)
        cents = centroids(seg, [code for code, _, _ in ents], grid)  # (E, 2)
        placed = [k for k, (_, _, kind) in enumerate(ents) if kind in ("object", "container")]
        offset[b], offset_w[b] = patch_offsets(cov[:, [1 + k for k in placed]], cents[placed], grid)
        row = {0: cov[:, 0]}
        for k, (_, text, _) in enumerate(ents):
            c = index.setdefault(text, len(texts))
            if c == len(texts):
                texts.append(text)
            row[c] = row.get(c, 0) + cov[:, 1 + k]  # two alike objects: one text covers both
        covers.append(row)
        for k, (code, _, kind) in enumerate(ents):
            if kind == "object":
                ob = rec["objects"][code]
                shape_cover[b, :, shapes.index(ob["shape"])] += cov[:, 1 + k]
                combo_cover[b, :, combo[ob["color"], ob["shape"]]] += cov[:, 1 + k]
        for c, v in row.items():
            if c:
                ent_image.append(b)
                ent_text.append(c)
                ent_on.append(on_patches(v))
        f = focus[b] if focus is not None else None
        ins = instruction(rec, rng, f)
        if ins is None:
            instructions.append(TABLE)
            continue
        text, roles = ins
        instructions.append(text)
        pos = token_roles(words(text), rec, roles)
        code_cov = {code: cov[:, 1 + k] for k, (code, _, _) in enumerate(ents)}
        code_cent = {code: cents[k] for k, (code, _, _) in enumerate(ents)}
        o = rec["objects"][roles["object"]]
        same_color = [i for i in code_cov if i < CONTAINER_SEG and rec["objects"][i]["color"] == o["color"]]
        obj_on = on_patches(code_cov[roles["object"]])
        targets = {
            "obj_color": np.any([on_patches(code_cov[i]) for i in same_color], axis=0),
            "obj_shape": obj_on,
            "eot": obj_on,
        }
        if roles["container"] >= 0:
            cc = rec["containers"][roles["container"]]["color"]
            same = [
                CONTAINER_SEG + j
                for j, c in enumerate(rec["containers"])
                if c["color"] == cc and CONTAINER_SEG + j in code_cov
            ]
            targets["cont_color"] = np.any([on_patches(code_cov[k]) for k in same], axis=0)
            targets["cont_kind"] = on_patches(code_cov[CONTAINER_SEG + roles["container"]])
        if GRIPPER_SEG in code_cov:
            targets["gripper"] = on_patches(code_cov[GRIPPER_SEG])
        entity = (roles["object"], roles["object"], CONTAINER_SEG + roles["container"])
        named = dict(zip(CENTRE_ROLES, entity))
        if roles["container"] < 0:
            del named["cont_kind"]
        for role, on in targets.items():
            if pos.get(role, -1) >= 0:
                tok_image.append(b)
                tok_pos.append(pos[role])
                tok_on.append(on)
                nan = np.full(2, np.nan, dtype=np.float32)
                tok_centre.append(code_cent[named[role]] if role in named else nan)
                tok_twin.append(role in ("obj_shape", "eot") and len(same_color) > 1)
                tok_combo.append(combo[o["color"], o["shape"]] if role in ("obj_shape", "eot") else -1)
    cover = np.zeros((len(recs), n, len(texts)), dtype=np.float32)  # (B, N, C)
    for b, row in enumerate(covers):
        for c, v in row.items():
            cover[b, :, c] = v

    def stack(rows: list[np.ndarray]) -> torch.Tensor:
        return torch.from_numpy(np.stack(rows)) if rows else torch.zeros(0, n, dtype=torch.bool)

    return DenseTargets(
        texts=texts,
        cover=torch.from_numpy(cover),
        ent_image=torch.tensor(ent_image, dtype=torch.long),
        ent_text=torch.tensor(ent_text, dtype=torch.long),
        ent_on=stack(ent_on),
        instructions=instructions,
        tok_image=torch.tensor(tok_image, dtype=torch.long),
        tok_pos=torch.tensor(tok_pos, dtype=torch.long),
        tok_on=stack(tok_on),
        shape_cover=torch.from_numpy(shape_cover),
        offset=torch.from_numpy(offset),
        offset_w=torch.from_numpy(offset_w),
        tok_centre=torch.from_numpy(np.stack(tok_centre)) if tok_centre else torch.zeros(0, 2),
        tok_twin=torch.tensor(tok_twin, dtype=torch.bool),
        combo_cover=torch.from_numpy(combo_cover),
        tok_combo=torch.tensor(tok_combo, dtype=torch.long),
    )
