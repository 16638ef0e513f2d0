"""Grounding measured the way the policy reads it: per token of the real instruction templates.

Why beside the sentence-embedding pointing of evaluate.py: Eq. 4 selects patches with the per-token
features f_l of the whole instruction ("move the red cube to the black bowl"), not with the
embedding of "the red cube". Both are measured on the held-out point renders:

- pointing per token role: the top patch of f_l[k] f_v^T lies on the named object (roles
  ``obj_color``, ``obj_shape``, ``eot``; ``best_object`` is the best of the three) or on the named
  container (``cont_color``, ``cont_kind``, ``best_container``); ``sentence`` is the EOT feature of
  "the {color} {shape}" (the sentence embedding) for comparison;
- Eq. 4's centre: the softmax(scale * f_l f_v^T)-weighted mean of the patch centres against the
  object's pixel centroid, in pixels, at 1/tau = 14.3 (the policy's initial tau 0.07) and 100 (its
  clamp, the sharpest selection the policy can learn).

Object-word templates come from the world (envs.tasks._phrase): pick-and-place phrasings when a
container is in view, poke phrasings and "pick up the ..." otherwise.
"""

from __future__ import annotations

import numpy as np
import torch

from otter_exp.envs.tasks import _phrase
from otter_exp.models.encoders import text_features
from otter_exp.pretrain.captions import MIN_PX
from otter_exp.pretrain.corpus import CONTAINER_SEG
from otter_exp.pretrain.dense_targets import POKE_EXTRA, coverage, on_patches, token_roles
from otter_exp.pretrain.readout import READOUTS, patch_features, preprocess
from otter_exp.pretrain.scenes import PRETRAIN_HELD_OUT, robot_seen

OBJECT_ROLES = ("obj_color", "obj_shape", "eot")
CONTAINER_ROLES = ("cont_color", "cont_kind")
CENTRE_SCALES = (1 / 0.07, 100.0)


def probes(rec: dict) -> list[tuple[str, dict]]:
    """(text, {"container": j or -1, "sentence": bool}) for one point scene; the target is object 0."""
    o = rec["objects"][0]
    obj = (o["color"], o["shape"])
    conts = [j for j, c in enumerate(rec["containers"]) if c.get("visible") and c.get("px", 0) >= MIN_PX]
    out = [(f"the {obj[0]} {obj[1]}", {"container": -1, "sentence": True})]
    if conts:
        c = rec["containers"][conts[0]]
        out += [
            (t, {"container": conts[0], "sentence": False})
            for t in _phrase("pnp", obj, (c["color"], c["kind"]))
        ]
    else:
        extra = tuple(t.format(t=f"{obj[0]} {obj[1]}") for t in POKE_EXTRA)
        out += [(t, {"container": -1, "sentence": False}) for t in _phrase("poke", obj, None) + extra]
    return out


def _groups(rec: dict) -> list[str]:
    o = rec["objects"][0]
    seen = "robot_seen" if robot_seen(o["color"], o["shape"]) else "robot_unseen"
    gs = [f"{rec['condition']}/{seen}", f"any/{seen}"]
    if (o["color"], o["shape"]) in PRETRAIN_HELD_OUT:
        gs.append("any/pretrain_held_out")
    return gs


def _patch_centres(grid: int, size: int) -> torch.Tensor:
    """(N, 2) pixel (x, y) centre of each patch, row-major like ViT's patch order."""
    step = size / grid
    ys, xs = torch.meshgrid(torch.arange(grid), torch.arange(grid), indexing="ij")
    return torch.stack([xs.flatten(), ys.flatten()], 1).float() * step + step / 2


@torch.no_grad()
def token_grounding(clip, tok, corpus, readouts=READOUTS, bs: int = 128) -> dict:
    """{"pointing": {readout: {role: {group: {acc, n}}}}, "centre_px": {readout: {role: {scale: ...}}}}."""
    grid = clip.visual.grid_size[0]
    size = corpus.image_size
    recs = corpus.records
    seg = np.asarray(corpus.seg)
    texts, meta = [], []  # one row per (scene, probe text)
    for b, rec in enumerate(recs):
        for text, info in probes(rec):
            texts.append(text)
            meta.append((b, info))
    tokens = tok(texts)  # (T, L)
    f_l = torch.cat(
        [text_features(clip, tokens[a : a + 512], tokens.shape[1])[0] for a in range(0, len(texts), 512)]
    )  # (T, L, D)
    # Target patches per scene: object 0 and each container.
    obj_on = [on_patches(coverage(s, [0], grid)[:, 0]) for s in seg]  # B x (N,)
    centres = _patch_centres(grid, size)  # (N, 2)
    out: dict = {"pointing": {}, "centre_px": {}}
    for ro in readouts:
        feats = []
        for a in range(0, len(recs), bs):
            x = preprocess(torch.from_numpy(np.array(corpus.images[a : a + bs])), clip)
            feats.append(patch_features(clip, x, ro))  # (b, N, D)
        feats = torch.cat(feats)  # (B, N, D)
        hits: dict[str, dict[str, list[float]]] = {}
        errs: dict[str, dict[float, list[float]]] = {}
        for t, (b, info) in enumerate(meta):
            rec = recs[b]
            sims = f_l[t] @ feats[b].T  # (L, N)
            words = tok.words(texts[t])
            if info["sentence"]:
                roles = {"sentence": len(words) + 1}
            else:
                roles = token_roles(words, rec, {"object": 0, "container": info["container"]})
            o = rec["objects"][0]
            for role, pos in roles.items():
                if pos < 0 or role == "gripper":
                    continue
                if role in CONTAINER_ROLES:
                    on = on_patches(coverage(seg[b], [CONTAINER_SEG + info["container"]], grid)[:, 0])
                else:
                    on = obj_on[b]
                hit = float(on[int(sims[pos].argmax())])
                for g in _groups(rec):
                    hits.setdefault(role, {}).setdefault(g, []).append(hit)
                if role not in CONTAINER_ROLES:
                    for sc in CENTRE_SCALES:
                        w = (sc * sims[pos]).softmax(-1)  # (N,) Eq. 4's selection
                        c = w @ centres  # (2,)
                        e = float(torch.dist(c, torch.tensor([o["cx"], o["cy"]])))
                        errs.setdefault(role, {}).setdefault(round(sc, 1), []).append(e)
        point = {
            role: {g: {"acc": round(float(np.mean(v)), 4), "n": len(v)} for g, v in sorted(gs.items())}
            for role, gs in hits.items()
        }
        best_roles = {}
        for best, roles in (("best_object", OBJECT_ROLES), ("best_container", CONTAINER_ROLES)):
            have = [r for r in roles if r in point]
            if have:  # one token for all groups: the best over all scenes, seen and unseen
                role = max(
                    have,
                    key=lambda r: np.mean(
                        [v["acc"] for g, v in point[r].items() if g.startswith("any/robot")]
                    ),
                )
                point[best] = point[role]
                best_roles[best] = role
        out["pointing"][ro] = point
        out.setdefault("best_roles", {})[ro] = best_roles
        out["centre_px"][ro] = {
            role: {
                str(sc): {
                    "median": round(float(np.median(v)), 2),
                    "mean": round(float(np.mean(v)), 2),
                    "n": len(v),
                }
                for sc, v in by.items()
            }
            for role, by in errs.items()
        }
    return out


ROLE_ORDER = ("sentence", *OBJECT_ROLES, "best_object", *CONTAINER_ROLES, "best_container")


def markdown_rows(m: dict, key: str, name: str) -> list[str]:
    """Table rows of token pointing, one per readout and role."""
    rows = []
    cols = [f"{c}/{s}" for c in ("none", "color", "shape") for s in ("robot_seen", "robot_unseen")]
    cols.append("any/pretrain_held_out")
    for ro, point in m[key]["pointing"].items():
        for role in ROLE_ORDER:
            if role not in point:
                continue
            g = point[role]
            cells = [f"{g[c]['acc']:.2f} ({g[c]['n']})" if c in g else "-" for c in cols]
            label = f"{role} ({m[key]['best_roles'][ro][role]})" if role.startswith("best") else role
            rows.append(f"| {name} | {ro} | {label} | " + " | ".join(cells) + " |")
    return rows
