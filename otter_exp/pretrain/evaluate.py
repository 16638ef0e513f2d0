"""Alignment metrics of an embedded encoder, on held-out renders, split by robot-seen / unseen.

    python -m otter_exp.pretrain.evaluate --model otter-emb-small --weights shipped

- zero-shot attribute classification (color, shape, color+shape) on single-object probe renders;
- retrieval (scene caption <-> image, R@1 / R@5) on multi-object renders;
- pointing: the top patch of f_l f_v^T lies on the named object, per readout (attn | value | out),
  for the trained and the same architecture untrained, with no distractor, a same-color or a
  same-shape distractor, with the sentence embedding of "the {color} {shape}";
- the same per token of the real instruction templates, as Eq. 4 reads them (object words,
  container words, EOT), and Eq. 4's softmax-weighted centre error in pixels (grounding.py).

Why the split: "robot-seen" objects are those the robot data may show (catalog.Split); the rest
appear only in pretraining, and OTTER's claim rests on them. Pretraining held-out color-shape
combinations (scenes.PRETRAIN_HELD_OUT) are reported too: they were never rendered for training.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from otter_exp.envs import catalog
from otter_exp.models.embedded import ASSETS, WordTokenizer, create_embedded, read_manifest
from otter_exp.pretrain.captions import MIN_PX
from otter_exp.pretrain.corpus import CORPUS_VERSION, generate
from otter_exp.pretrain.data import Corpus
from otter_exp.pretrain.grounding import markdown_rows, token_grounding
from otter_exp.pretrain.readout import READOUTS, patch_features, preprocess
from otter_exp.pretrain.scenes import PRETRAIN_HELD_OUT, robot_seen

HIT_COVERAGE = 0.125  # a patch is "on" the object if the object covers >= 1/8 of it (or most of it)
PROBE_SMALL = {"n": 60, "seed": 123}  # the fixed probe set the tests re-render


def _batches(n: int, bs: int):
    for a in range(0, n, bs):
        yield slice(a, min(a + bs, n))


@torch.no_grad()
def image_embeddings(clip, images: np.ndarray, bs: int = 128) -> torch.Tensor:
    out = [
        clip.encode_image(preprocess(torch.from_numpy(np.array(images[s])), clip), normalize=True)
        for s in _batches(len(images), bs)
    ]
    return torch.cat(out)  # (N, D)


@torch.no_grad()
def text_embeddings(clip, tok: WordTokenizer, texts: list[str]) -> torch.Tensor:
    return torch.cat([clip.encode_text(tok(texts[s]), normalize=True) for s in _batches(len(texts), 512)])


def object_groups(color: str, shape: str) -> list[str]:
    groups = ["all", "robot_seen" if robot_seen(color, shape) else "robot_unseen"]
    if (color, shape) in PRETRAIN_HELD_OUT:
        groups.append("pretrain_held_out")
    return groups


def _mean_by_group(values: list[float], groups: list[list[str]]) -> dict:
    out: dict[str, dict] = {}
    for v, gs in zip(values, groups):
        for g in gs:
            out.setdefault(g, []).append(v)
    return {g: {"acc": round(float(np.mean(v)), 4), "n": len(v)} for g, v in sorted(out.items())}


@torch.no_grad()
def object_patch_embeddings(clip, images: np.ndarray, seg: np.ndarray, readout: str = "attn",
                            bs: int = 128) -> torch.Tensor:
    """(N, D) normalised mean of object 0's patch features (``readout``), weighted by how much of each
    patch it covers: what Eq. 4 can select of that object, read without the global pooling."""
    grid = clip.visual.grid_size[0]
    out = []
    for s in _batches(len(images), bs):
        x = preprocess(torch.from_numpy(np.array(images[s])), clip)
        f = patch_features(clip, x, readout)  # (b, P, D)
        w = torch.from_numpy(patch_coverage(np.asarray(seg[s]), 0, grid)).float()  # (b, P)
        out.append(torch.nn.functional.normalize((w[..., None] * f).sum(1), dim=-1))
    return torch.cat(out)


@torch.no_grad()
def zero_shot(clip, tok: WordTokenizer, corpus: Corpus) -> dict:
    """Color (10-way), shape (6-way) and color+shape (60-way) zero-shot accuracy on probe renders, and
    ``shape_dense``: the 6-way shape read from the object's X_attn patches (the readout Eq. 4 selects
    from) instead of the global embedding."""
    keep = [i for i, r in enumerate(corpus.records) if r["objects"][0]["px"] >= MIN_PX]
    img = image_embeddings(clip, corpus.images[keep])  # (N, D)
    dense = object_patch_embeddings(clip, corpus.images[keep], np.asarray(corpus.seg)[keep])  # (N, D)
    colors, shapes = list(catalog.COLORS), list(catalog.SHAPES)
    combos = [(c, s) for c in colors for s in shapes]
    prompts = {
        "color": (colors, [f"a {c} object" for c in colors]),
        "shape": (shapes, [f"a {s}" for s in shapes]),
        "color_shape": (combos, [f"a {c} {s}" for c, s in combos]),
        "shape_dense": (shapes, [f"a {s}" for s in shapes]),
    }
    objs = [corpus.records[i]["objects"][0] for i in keep]
    groups = [object_groups(o["color"], o["shape"]) for o in objs]
    out = {}
    for task, (labels, texts) in prompts.items():
        feats = dense if task == "shape_dense" else img
        pred = (feats @ text_embeddings(clip, tok, texts).T).argmax(1).tolist()  # (N,)
        truth = [
            o["color"] if task == "color" else (o["color"], o["shape"]) if task == "color_shape"
            else o["shape"] for o in objs
        ]
        out[task] = _mean_by_group([float(labels[p] == t) for p, t in zip(pred, truth)], groups)
    return out


def scene_caption(rec: dict) -> str:
    """The deterministic list caption of a scene's visible objects (retrieval queries)."""
    names = []
    for o in sorted((o for o in rec["objects"] if o["px"] >= MIN_PX), key=lambda o: o["cx"]):
        n = f"a {o['color']} {o['shape']}"
        if n not in names:
            names.append(n)
    return (
        ", ".join(names[:-1]) + " and " + names[-1] if len(names) > 1 else (names[0] if names else "a table")
    )


@torch.no_grad()
def retrieval(clip, tok: WordTokenizer, corpus: Corpus) -> dict:
    """Image <-> scene caption recall@1/@5; a caption shared by several images counts any of them."""
    img = image_embeddings(clip, corpus.images)  # (N, D)
    caps = [scene_caption(r) for r in corpus.records]
    txt = text_embeddings(clip, tok, caps)  # (N, D)
    sim = img @ txt.T  # (N, N)
    same = torch.tensor([[a == b for b in caps] for a in caps])  # (N, N) caption identical
    groups = [
        [
            "all",
            "robot_seen"
            if all(robot_seen(o["color"], o["shape"]) for o in r["objects"] if o["px"] >= MIN_PX)
            else "any_robot_unseen",
        ]
        for r in corpus.records
    ]
    out = {}
    for k in (1, 5):
        i2t = same.gather(1, sim.topk(k, 1).indices).any(1).float().tolist()
        t2i = same.gather(1, sim.T.topk(k, 1).indices).any(1).float().tolist()
        out[f"i2t_R@{k}"] = _mean_by_group(i2t, groups)
        out[f"t2i_R@{k}"] = _mean_by_group(t2i, groups)
    return out


def patch_coverage(seg: np.ndarray, obj: int, grid: int) -> np.ndarray:
    """seg (N, H, W) object indices -> (N, grid*grid) fraction of each patch covered by ``obj``."""
    n, h, w = seg.shape
    m = (seg == obj).reshape(n, grid, h // grid, grid, w // grid).mean(axis=(2, 4))  # (N, g, g)
    return m.reshape(n, grid * grid)


def on_target(cov: np.ndarray) -> np.ndarray:
    """(N, P) coverage -> (N, P) bool: patches that count as "on" the object."""
    best = np.zeros_like(cov, dtype=bool)
    best[np.arange(len(cov)), cov.argmax(1)] = True
    return (cov >= HIT_COVERAGE) | best


@torch.no_grad()
def pointing(clip, tok: WordTokenizer, corpus: Corpus, readouts=READOUTS) -> dict:
    """Fraction of scenes where argmax_p f_l . f_v[p] lands on the named object (object 0)."""
    grid = clip.visual.grid_size[0]
    recs = corpus.records
    caps = [f"the {r['objects'][0]['color']} {r['objects'][0]['shape']}" for r in recs]
    txt = text_embeddings(clip, tok, caps)  # (N, D)
    ok = on_target(patch_coverage(np.asarray(corpus.seg), 0, grid))  # (N, P)
    groups = []
    for r in recs:
        o = r["objects"][0]
        gs = [f"{r['condition']}/{g}" for g in object_groups(o["color"], o["shape"])]
        groups.append(gs + [f"any/{g.split('/')[1]}" for g in gs])
    out = {"chance": _mean_by_group(ok.mean(1).tolist(), groups)}
    for ro in readouts:
        top = []
        for s in _batches(len(recs), 128):
            x = preprocess(torch.from_numpy(np.array(corpus.images[s])), clip)
            f = patch_features(clip, x, ro)  # (b, P, D)
            top.append(torch.einsum("bpd,bd->bp", f, txt[s]).argmax(1))
        top = torch.cat(top).numpy()
        out[ro] = _mean_by_group(ok[np.arange(len(recs)), top].astype(float).tolist(), groups)
    return out


@torch.no_grad()
def inference_speed(clip, readout: str = "value", bs: int = 64, reps: int = 3) -> float:
    """Images/s of patch-feature encoding on this machine's current torch threads."""
    size = clip.visual.image_size[0]
    x = torch.randn(bs, 3, size, size)
    patch_features(clip, x, readout)
    t = time.time()
    for _ in range(reps):
        patch_features(clip, x, readout)
    return round(bs * reps / (time.time() - t), 1)


def ensure_eval_sets(
    root: str | Path, size: int, n_point: int = 1500, n_probe: int = 540
) -> tuple[Path, Path]:
    """Render the held-out point and probe sets if they are not there (fixed seeds 1 and 2), one pair
    per image size (the 96-px pair keeps its old place, ``root/point`` and ``root/probe``)."""
    root = Path(root) if size == 96 else Path(root) / f"{size}px"
    point, probe = root / "point", root / "probe"
    if not _current(point, size):
        generate(point, n_point, "point", seed=1, size=size)
    if not _current(probe, size):
        generate(probe, n_probe, "probe", seed=2, size=size)
    return point, probe


def _current(path: Path, size: int) -> bool:
    """A rendered set of the current corpus version (containers segmented) at ``size`` px is at ``path``."""
    meta = path / "meta.json"
    if not (path / "scenes.jsonl").exists() or not meta.exists():
        return False
    m = json.loads(meta.read_text())
    return m.get("corpus_version", 1) >= CORPUS_VERSION and m.get("image_size", size) == size


def probe_small_accuracy(clip, tok: WordTokenizer, workdir: str | Path) -> dict:
    """Zero-shot accuracy on the small fixed probe set that the tests re-render."""
    size = clip.visual.image_size[0]
    path = Path(workdir) / ("probe_small" if size == 96 else f"{size}px/probe_small")
    if not (path / "scenes.jsonl").exists():
        generate(
            path,
            PROBE_SMALL["n"],
            "probe",
            seed=PROBE_SMALL["seed"],
            size=size,
            progress=False,
        )
    zs = zero_shot(clip, tok, Corpus(path))
    return {task: zs[task]["all"]["acc"] for task in zs}


def evaluate(model: str, weights: str, eval_root: str | Path, seed: int = 0) -> dict:
    """Every metric for one model; the untrained baseline uses the same architecture, seed ``seed``."""
    tok = WordTokenizer.load()
    clip = create_embedded(model, weights)
    size = clip.visual.image_size[0]
    point, probe = ensure_eval_sets(eval_root, size)
    pc, qc = Corpus(point), Corpus(probe)
    torch.manual_seed(seed)
    untrained = create_embedded(model, "none")
    return {
        "model": model,
        "weights": weights,
        "eval_sets": {"point": {"n": len(pc), "seed": 1}, "probe": {"n": len(qc), "seed": 2}},
        "eval_world_hash": json.loads((point / "meta.json").read_text()).get("world_hash", "unrecorded"),
        "hit_rule": f"top patch covered >= {HIT_COVERAGE} by the target, or the target's best-covered patch",
        "zero_shot": zero_shot(clip, tok, qc),
        "retrieval": retrieval(clip, tok, pc),
        "pointing": pointing(clip, tok, pc),
        "pointing_untrained": pointing(untrained, tok, pc),
        "pointing_tokens": token_grounding(clip, tok, pc),
        "pointing_tokens_untrained": token_grounding(untrained, tok, pc),
        "zero_shot_untrained": zero_shot(untrained, tok, qc),
        "probe_small": probe_small_accuracy(clip, tok, eval_root),
        "inference_images_per_s": {ro: inference_speed(clip, ro) for ro in READOUTS},
        "threads": torch.get_num_threads(),
    }


def markdown(m: dict) -> str:
    """A readable table of the headline numbers."""
    lines = [
        f"# Metrics of {m['model']} ({m['weights']})",
        "",
        f"Hit rule for pointing: {m['hit_rule']}.",
        "",
        "## Zero-shot classification (probe renders)",
        "",
        "| task | all | robot-seen | robot-unseen | pretrain held-out combos |",
        "|---|---|---|---|---|",
    ]
    for task, g in m["zero_shot"].items():
        cells = [
            f"{g[k]['acc']:.3f} (n={g[k]['n']})" if k in g else "-"
            for k in ("all", "robot_seen", "robot_unseen", "pretrain_held_out")
        ]
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Pointing (top patch on the named object)",
        "",
        "| model | readout | distractor | robot-seen | robot-unseen | held-out combos | chance (unseen) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, key in (("trained", "pointing"), ("untrained", "pointing_untrained")):
        for ro in READOUTS:
            for cond in ("none", "color", "shape", "any"):
                g = m[key][ro]
                ch = m[key]["chance"].get(f"{cond}/robot_unseen", {}).get("acc", float("nan"))

                def cell(k, g=g, cond=cond):
                    v = g.get(f"{cond}/{k}")
                    return f"{v['acc']:.3f} (n={v['n']})" if v else "-"

                lines.append(
                    f"| {name} | {ro} | {cond} | {cell('robot_seen')} | {cell('robot_unseen')} | "
                    f"{cell('pretrain_held_out')} | {ch:.3f} |"
                )
    if "pointing_tokens" in m:
        cols = [f"{c} ({s})" for c in ("none", "same color", "same shape") for s in ("seen", "unseen")]
        lines += [
            "",
            "## Pointing per instruction token (as Eq. 4 reads it)",
            "",
            "Top patch of the token's f_l f_v^T on the named object (container for cont_* roles); "
            "sentence = EOT of 'the {color} {shape}'; best_* = the best token over all scenes. "
            "Cells: accuracy (n).",
            "",
            "| weights | readout | token | " + " | ".join(cols) + " | held-out combos |",
            "|---|---|---|" + "---|" * (len(cols) + 1),
        ]
        lines += markdown_rows(m, "pointing_tokens", "trained")
        lines += markdown_rows(m, "pointing_tokens_untrained", "untrained")
        lines += [
            "",
            "## Eq. 4 centre error (softmax-weighted patch centre to the object's centroid, px)",
            "",
            "| weights | readout | token | 1/tau | median | mean | n |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, key in (("trained", "pointing_tokens"), ("untrained", "pointing_tokens_untrained")):
            for ro, roles in m[key]["centre_px"].items():
                for role, by in roles.items():
                    for sc, v in by.items():
                        lines.append(
                            f"| {name} | {ro} | {role} | {float(sc):.1f} | {v['median']:.1f} | "
                            f"{v['mean']:.1f} | {v['n']} |"
                        )
    lines += [
        "",
        "## Retrieval (scene caption <-> image)",
        "",
        "| metric | all | robot-seen | any robot-unseen |",
        "|---|---|---|---|",
    ]
    for k, g in m["retrieval"].items():
        lines.append(
            f"| {k} | "
            + " | ".join(
                f"{g[x]['acc']:.3f}" if x in g else "-" for x in ("all", "robot_seen", "any_robot_unseen")
            )
            + " |"
        )
    lines += [
        "",
        f"Inference (patch features, {m['threads']} threads): {m['inference_images_per_s']} images/s.",
        "",
    ]
    return "\n".join(lines)


def write_metrics(m: dict, out_dir: str | Path | None = None) -> Path:
    out_dir = Path(out_dir) if out_dir is not None else ASSETS / "metrics"
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{m['model']}.json"
    path.write_text(json.dumps(m, indent=1))
    (out_dir / f"{m['model']}.md").write_text(markdown(m))
    return path


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="Alignment metrics of an embedded encoder")
    p.add_argument("--model", default="otter-emb-small")
    p.add_argument("--weights", default="shipped", help="shipped | none | path to .safetensors")
    p.add_argument(
        "--eval-root", default="data_cache/pretrain/eval", help="held-out renders (made if missing)"
    )
    p.add_argument("--out", default=str(ASSETS / "metrics"), help="folder for <model>.json and .md")
    p.add_argument("--threads", type=int, default=1, help="1 on a shared 2-core machine")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    m = evaluate(a.model, a.weights, a.eval_root)
    if a.weights == "shipped":  # keep the provenance next to the numbers
        m["train_summary"] = read_manifest()[a.model]["train_summary"]
    print(f"wrote {write_metrics(m, a.out)}")
    print(markdown(m))


if __name__ == "__main__":
    main()
