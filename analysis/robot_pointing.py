"""Does the encoder find the named object in the robot's own frames? Pointing and shape, per camera.

The encoder's metrics (``pretrain.evaluate``) are measured on held-out pretraining renders. This reads
the frames a policy starts from instead: the first frame of episodes of the robot's own suites (train
and unseen pick-and-place, both cameras, the world's distractors and containers) with the instruction
the episode gives. Two questions, answered per camera and per distractor condition:

- **pointing**: does the top patch of f_l f_v^T (the per-token features Eq. 4 selects with: the
  object's colour word, its shape word, EOT) lie on the target object? And how often on a distractor of
  the same colour instead (where only shape can decide)?
- **containers**: does the top patch of the container's colour and kind words lie on the target
  container, or on the other one (split by whether it shares the target's colour or kind)?
- **words**: how alike are the shape word's features across shapes (and the colour word's across
  colours), as Eq. 4 reads them?
- **shape**: is shape in the patch features at all? A linear probe on each object's coverage-weighted
  patch feature (trained on 70% of the objects, tested on the rest) next to the zero-shot shape read
  through the text tower (the shape word of "the {colour} {shape}", the true colour given). A probe
  well above a chance-level zero-shot says the text side, not the image side, loses shape.

    python -m analysis.robot_pointing [--encoder emb_small] [--episodes 60] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from omegaconf import OmegaConf

from otter_exp.envs import catalog
from otter_exp.envs.episode import TabletopTaskEnv
from otter_exp.models.embedded import load_embedded
from otter_exp.models.encoders import text_features
from otter_exp.pretrain.corpus import CONTAINER_SEG, label_fixtures
from otter_exp.pretrain.dense_targets import HIT_COVERAGE, coverage, on_patches
from otter_exp.pretrain.readout import patch_features, preprocess

CONF = Path(__file__).resolve().parents[1] / "conf" / "encoder"
SUITES = ("pnp_train", "pnp_unseen")
CAMERAS = ("primary", "wrist")
ROLES = ("color", "shape", "eot")
SHAPES = tuple(catalog.SHAPES)


def first_frames(suite: str, episodes: int, size: int, seed: int = 1000) -> list[dict]:
    """The first frame of ``episodes`` episodes (task i % tasks, episode seed seed + i) of a suite:
    {suite, instruction, objects [(color, shape)], containers [(color, kind)], rgb {camera: (H, W, 3)},
    seg {camera: (H, W)}}; the target is object 0 and the target container container 0; seg codes are
    object indices, containers CONTAINER_SEG + j (-1 elsewhere)."""
    env = TabletopTaskEnv(suite, seed=0, image_size=size, cameras=CAMERAS)
    out = []
    try:
        for i in range(episodes):
            obs = env.reset(task_index=i % len(env.suite), episode_seed=seed + i)
            label_fixtures(env.scene)  # containers segmented too (CONTAINER_SEG + j)
            frames = {c: env.scene.render(c, size=size, segmentation=True) for c in CAMERAS}
            out.append({
                "suite": suite,
                "instruction": obs["instruction"],
                "objects": [(o.color, o.shape) for o in env.layout.objects],
                "containers": [(c.color, c.kind) for c in env.layout.containers],
                "rgb": {c: f[0] for c, f in frames.items()},
                "seg": {c: f[1] for c, f in frames.items()},
            })
    finally:
        env.close()
    return out


@torch.no_grad()
def _patches(clip, frame: dict, cam: str, readout: str) -> torch.Tensor:
    """The frame's (N, D) patch features from ``cam``, encoded once per frame, camera and readout
    (pointing and the shape probe read the same frames)."""
    memo = frame.setdefault("_patches", {})  # (cam, readout) -> (the encoder, its features)
    hit = memo.get((cam, readout))
    if hit is None or hit[0] is not clip:  # the memo holds the encoder it came from: no stale reuse
        x = preprocess(torch.from_numpy(np.ascontiguousarray(frame["rgb"][cam])[None]), clip)  # (1, 3, H, W)
        hit = memo[(cam, readout)] = (clip, patch_features(clip, x, readout)[0])  # (N, D)
    return hit[1]


def _role_positions(words: list[str], color: str, shape: str) -> dict[str, int]:
    """Token positions (SOT = 0) of the target's colour and shape words and of EOT."""
    for i in range(len(words) - 1):
        if words[i : i + 2] == [color, shape]:
            return {"color": i + 1, "shape": i + 2, "eot": len(words) + 1}
    raise ValueError(f"the instruction {' '.join(words)!r} does not name the {color} {shape}")


@torch.no_grad()
def pointing(clip, tok, frames: list[dict], readout: str) -> pd.DataFrame:
    """One row per (frame, camera, role): hit (top patch on the target), on_same_color (top patch on
    a distractor of the target's colour), on_container (on a bowl or plate of the target's colour),
    condition (same_color when such a distractor is in the layout, else same_color_container when such
    a container is, else other), target_px (the target's visible pixels)."""
    grid = clip.visual.grid_size[0]
    rows = []
    for f in frames:
        color, shape = f["objects"][0]
        twins = [i for i, o in enumerate(f["objects"]) if i and o[0] == color]
        hued = [CONTAINER_SEG + j for j, (c, _) in enumerate(f.get("containers", [])) if c == color]
        cond = "same_color" if twins else "same_color_container" if hued else "other"
        tokens = tok([f["instruction"]])  # (1, L)
        f_l, _ = text_features(clip, tokens, tokens.shape[1])  # (1, L, D)
        pos = _role_positions(tok.words(f["instruction"]), color, shape)
        for cam in CAMERAS:
            seg = f["seg"][cam]
            fv = _patches(clip, f, cam, readout)  # (N, D)
            on = on_patches(coverage(seg, [0], grid)[:, 0])  # (N,)
            twin_on = (coverage(seg, twins, grid).max(1) >= HIT_COVERAGE) if twins else np.zeros_like(on)
            cont_on = (coverage(seg, hued, grid).max(1) >= HIT_COVERAGE) if hued else np.zeros_like(on)
            for role, p in pos.items():
                top = int((f_l[0, p] @ fv.T).argmax())
                rows.append({"suite": f["suite"], "camera": cam, "condition": cond, "role": role,
                             "hit": bool(on[top]), "on_same_color": bool(twin_on[top]),
                             "on_container": bool(cont_on[top]), "target_px": int((seg == 0).sum())})
    return pd.DataFrame(rows)


def _container_positions(words: list[str], color: str, kind: str) -> dict[str, int]:
    """Token positions (SOT = 0) of the target container's colour and kind words."""
    for i in range(len(words) - 2, -1, -1):  # the container comes last in every phrasing
        if words[i : i + 2] == [color, kind]:
            return {"cont_color": i + 1, "cont_kind": i + 2}
    raise ValueError(f"the instruction {' '.join(words)!r} does not name the {color} {kind}")


@torch.no_grad()
def container_pointing(clip, tok, frames: list[dict], readout: str) -> pd.DataFrame:
    """One row per (frame with containers, camera, container word): hit (top patch on the target
    container), on_other (on the other container instead), condition (same_color_container when the
    other container has the target's colour, same_kind_container when its kind, else other). Where a
    policy puts the object down is decided by these words."""
    grid = clip.visual.grid_size[0]
    rows = []
    for f in frames:
        conts = f.get("containers", [])
        if not conts:
            continue
        color, kind = conts[0]
        others = list(range(1, len(conts)))
        cond = ("same_color_container" if any(conts[j][0] == color for j in others)
                else "same_kind_container" if any(conts[j][1] == kind for j in others) else "other")
        tokens = tok([f["instruction"]])  # (1, L)
        f_l, _ = text_features(clip, tokens, tokens.shape[1])  # (1, L, D)
        pos = _container_positions(tok.words(f["instruction"]), color, kind)
        for cam in CAMERAS:
            seg = f["seg"][cam]
            if not (seg == CONTAINER_SEG).any():
                continue  # the target container is out of this camera's view
            fv = _patches(clip, f, cam, readout)  # (N, D)
            on = on_patches(coverage(seg, [CONTAINER_SEG], grid)[:, 0])  # (N,)
            codes = [CONTAINER_SEG + j for j in others]
            other_on = (coverage(seg, codes, grid).max(1) >= HIT_COVERAGE) if codes else np.zeros_like(on)
            for role, p in pos.items():
                top = int((f_l[0, p] @ fv.T).argmax())
                rows.append({"suite": f["suite"], "camera": cam, "condition": cond, "role": role,
                             "hit": bool(on[top]), "on_other": bool(other_on[top]),
                             "target_px": int((seg == CONTAINER_SEG).sum())})
    return pd.DataFrame(rows)


@torch.no_grad()
def _object_features(clip, frames: list[dict], readout: str, min_px: int = 6):
    """Coverage-weighted mean patch feature of every visible object: (M, D), shape ids (M,), colours."""
    grid = clip.visual.grid_size[0]
    feats, shapes, colors = [], [], []
    for f in frames:
        for cam in CAMERAS:
            seg = f["seg"][cam]
            fv = _patches(clip, f, cam, readout)  # (N, D)
            cov = torch.from_numpy(coverage(seg, list(range(len(f["objects"]))), grid))  # (N, E)
            for i, (color, shape) in enumerate(f["objects"]):
                if (seg == i).sum() < min_px:
                    continue
                w = cov[:, i]
                feats.append(w @ fv / w.sum())
                shapes.append(SHAPES.index(shape))
                colors.append(color)
    x = torch.nn.functional.normalize(torch.stack(feats), dim=-1)  # (M, D)
    return x, torch.tensor(shapes), colors


def shape_probe(clip, tok, frames: list[dict], readout: str, steps: int = 1500, seed: int = 0) -> dict:
    """Linear-probe shape accuracy of the object features (70/30 split) and the zero-shot accuracy
    through the text tower on the same test objects; chance and majority beside them."""
    x, y, colors = _object_features(clip, frames, readout)
    g = torch.Generator().manual_seed(seed)
    perm = torch.randperm(len(y), generator=g)
    tr, te = perm[: int(0.7 * len(y))], perm[int(0.7 * len(y)) :]
    if len(te) == 0 or len(set(y[tr].tolist())) < 2:
        raise ValueError(f"{len(y)} visible objects are too few for a shape probe; use more episodes")
    torch.manual_seed(seed)
    head = torch.nn.Linear(x.shape[1], len(SHAPES))
    opt = torch.optim.Adam(head.parameters(), lr=1e-2, weight_decay=1e-4)
    with torch.enable_grad():
        for _ in range(steps):
            loss = torch.nn.functional.cross_entropy(head(10 * x[tr]), y[tr])
            opt.zero_grad()
            loss.backward()
            opt.step()
    probe = float((head(10 * x[te]).argmax(1) == y[te]).float().mean())
    hits = []
    for j in te.tolist():
        tokens = tok([f"the {colors[j]} {s}" for s in SHAPES])  # (S, L)
        f_l, _ = text_features(clip, tokens, tokens.shape[1])  # (S, L, D)
        hits.append(int((f_l[:, 3] @ x[j]).argmax()) == int(y[j]))  # the shape word (SOT the c s)
    return {"objects": len(y), "test": len(te), "linear_probe": round(probe, 3),
            "zero_shot_shape_word": round(float(np.mean(hits)), 3), "chance": round(1 / len(SHAPES), 3),
            "majority": round(float(np.bincount(y[te].numpy()).max() / len(te)), 3)}


@torch.no_grad()
def word_similarity(clip, tok, colors=("red", "blue", "green", "yellow"), container="the black bowl") -> dict:
    """Mean cosine similarity, between different shapes, of the shape word's per-token features in
    "move the {colour} {shape} to {container}" (averaged over ``colors``), and of the colour word's
    between different colours (shape fixed). The text side of Eq. 4: shape words that are all alike
    cannot select one of two same-coloured objects, whatever the image side holds."""

    def off_diagonal(f: torch.Tensor) -> float:  # f (S, D), L2-normalised rows
        sim = f @ f.T
        return float(sim[~torch.eye(len(f), dtype=torch.bool)].mean())

    shape_sims = []
    for c in colors:
        tokens = tok([f"move the {c} {s} to {container}" for s in SHAPES])  # (S, L)
        f_l, _ = text_features(clip, tokens, tokens.shape[1])  # (S, L, D); SOT move the c s
        shape_sims.append(off_diagonal(f_l[:, 4]))
    tokens = tok([f"move the {c} {SHAPES[0]} to {container}" for c in colors])
    f_l, _ = text_features(clip, tokens, tokens.shape[1])
    colour_sim = off_diagonal(f_l[:, 3])
    return {"shape_word": round(float(np.mean(shape_sims)), 3), "colour_word": round(colour_sim, 3)}


def summarise(df: pd.DataFrame, wrong: str = "on_same_color") -> pd.DataFrame:
    """Hit and wrong-entity rates (``wrong``: on_same_color for objects, on_other for containers; and
    on_container, a bowl or plate of the object's colour, when recorded) per suite, camera, condition
    and role."""
    extra = {"on_container": ("on_container", "mean")} if "on_container" in df.columns else {}
    return (df.groupby(["suite", "camera", "condition", "role"])
              .agg(n=("hit", "size"), hit=("hit", "mean"), **{wrong: (wrong, "mean")}, **extra,
                   target_px=("target_px", "median"))
              .round(3).reset_index())


def load_encoder(name: str, weights: str | None = None):
    """(clip, tokenizer, readout, image size) of an embedded encoder config in conf/encoder."""
    path = CONF / f"{name}.yaml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in CONF.glob("emb_*.yaml")))
        raise ValueError(f"unknown embedded encoder {name!r}; known: {known}")
    cfg = OmegaConf.load(path)
    if cfg.get("kind") != "embedded":
        raise ValueError(f"{name} is not an embedded encoder (kind={cfg.get('kind')})")
    clip, tok = load_embedded({"model": cfg.model, "pretrained": weights or cfg.pretrained,
                               "image_size": cfg.image_size})
    return clip, tok, str(cfg.readout), int(cfg.image_size)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--encoder", default="emb_small", help="an embedded encoder of conf/encoder")
    ap.add_argument("--weights", default=None, help="shipped (the config's) | none | a safetensors path")
    ap.add_argument("--episodes", type=int, default=60, help="first frames per suite")
    ap.add_argument("--out", default=None, help="folder for pointing.csv and summary.json")
    a = ap.parse_args(argv)
    if a.episodes < 1:
        ap.error("--episodes must be >= 1")
    clip, tok, readout, size = load_encoder(a.encoder, a.weights)
    frames = [f for s in SUITES for f in first_frames(s, a.episodes, size)]
    df = pointing(clip, tok, frames, readout)
    table = summarise(df)
    conts = summarise(container_pointing(clip, tok, frames, readout), wrong="on_other")
    probe = shape_probe(clip, tok, frames, readout)
    words = word_similarity(clip, tok)
    print(table.to_string(index=False))
    print(conts.to_string(index=False))
    print(json.dumps(probe))
    print("cosine similarity of the words' features across shapes / colours:", json.dumps(words))
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        table.to_csv(out / "pointing.csv", index=False)
        conts.to_csv(out / "container_pointing.csv", index=False)
        (out / "summary.json").write_text(json.dumps(
            {"encoder": a.encoder, "weights": a.weights or "shipped", "readout": readout,
             "episodes": a.episodes, "shape": probe, "word_similarity": words}, indent=1))


if __name__ == "__main__":
    main()
