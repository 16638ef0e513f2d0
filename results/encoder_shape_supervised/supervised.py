"""Can the embedded image tower learn shape when asked for nothing else? Supervised, against the pixels.

The supervised CNN on object crops names 83% of the shapes (93% in the primary camera) of the corpus
(`results/pixel_shape`, "More crops and more steps"); the encoder's object features hold ~0.3-0.4.
This trains the tower itself (weights from ``--weights``), with one loss only: each object's
X_attn patch features pooled over its patch coverage, a linear head, cross-entropy against its shape
(6 classes), on the corpus's first ``--train-images`` images; it then reports the head's accuracy on
the next ``--test-images`` images (objects of >= 4 visible pixels, as the CNN; by camera kind and
visible pixels). High: the tower can hold shape and the pretraining objective does not ask for it
hard enough. Low: the tower's layout (8-px linear patches) is the limit.

    python results/encoder_shape_supervised/supervised.py [--encoder emb_small] [--weights shipped] \
        [--minutes 12] [--label NAME]
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from analysis.robot_pointing import load_encoder
from otter_exp.envs import catalog
from otter_exp.pretrain.data import Corpus
from otter_exp.pretrain.dense_targets import coverage
from otter_exp.pretrain.readout import patch_features, preprocess

SHAPES = list(catalog.SHAPES)
BINS = {"4-40": (4, 40), "40-100": (40, 100), "100+": (100, 10**9)}


def objects_of(corpus: Corpus, i: int, grid: int, min_px: int = 4):
    """-> coverage (N, K) of image i's visible objects, their shape labels (K,), visible pixels (K,)."""
    rec = corpus.records[i]
    keep = [k for k, o in enumerate(rec["objects"]) if o["px"] >= min_px]
    cov = coverage(np.asarray(corpus.seg[i]), keep, grid) if keep else np.zeros((grid * grid, 0), np.float32)
    labels = [SHAPES.index(rec["objects"][k]["shape"]) for k in keep]
    return cov, labels, [rec["objects"][k]["px"] for k in keep]


def pooled(clip, corpus, ii, grid):
    """(M, D) coverage-pooled X_attn features of the objects of images ii, labels (M,), px (M,), kinds."""
    x = preprocess(torch.from_numpy(np.ascontiguousarray(corpus.images[ii])), clip)  # (B, 3, H, W)
    feats = patch_features(clip, x, "attn")  # (B, N, D)
    out, ys, px, kinds = [], [], [], []
    for b, i in enumerate(ii):
        cov, labels, pix = objects_of(corpus, int(i), grid)
        if not labels:
            continue
        c = torch.from_numpy(cov)  # (N, K)
        out.append((c.T @ feats[b]) / c.sum(0)[:, None].clamp_min(1e-6))  # (K, D)
        ys += labels
        px += pix
        kinds += [corpus.records[int(i)]["camera"]["kind"]] * len(labels)
    return torch.cat(out), torch.tensor(ys), np.array(px), np.array(kinds)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--encoder", default="emb_small")
    ap.add_argument("--weights", default="shipped", help="shipped | none | a safetensors path")
    ap.add_argument("--minutes", type=float, default=12.0)
    ap.add_argument("--batch", type=int, default=32, help="images per step")
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--train-images", type=int, default=16000)
    ap.add_argument("--test-images", type=int, default=2000)
    ap.add_argument("--label", default=None)
    a = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    clip, _, _, _ = load_encoder(a.encoder, None if a.weights == "shipped" else a.weights)
    corpus = Corpus("data_cache/pretrain/train")
    grid = clip.visual.grid_size[0]
    dim = clip.visual.output_dim
    head = torch.nn.Linear(dim, len(SHAPES))
    params = list(clip.visual.parameters()) + list(head.parameters())
    opt = torch.optim.AdamW(params, a.lr, weight_decay=0.05)
    clip.train()
    rng = np.random.default_rng(0)
    t0, step, log = time.time(), 0, []
    while time.time() - t0 < a.minutes * 60:
        ii = np.sort(rng.choice(a.train_images, a.batch, replace=False))
        f, y, _, _ = pooled(clip, corpus, ii, grid)
        logits = head(f * 10.0)  # unit-norm features: a fixed gain so the head need not learn scale
        loss = F.cross_entropy(logits, y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        if step % 50 == 0:
            acc = float((logits.argmax(1) == y).float().mean())
            minutes = round((time.time() - t0) / 60, 2)
            log.append({"step": step, "minutes": minutes, "loss": round(loss.item(), 4),
                        "train_acc": round(acc, 3)})
            print(json.dumps(log[-1]), flush=True)
        step += 1
    clip.eval()
    hits, pxs, kinds = [], [], []
    with torch.no_grad():
        test = np.arange(a.train_images, a.train_images + a.test_images)
        for s in range(0, len(test), 100):
            f, y, px, kind = pooled(clip, corpus, test[s:s + 100], grid)
            hits.append((head(f * 10.0).argmax(1) == y).numpy())
            pxs.append(px)
            kinds.append(kind)
    hit, px, kind = np.concatenate(hits), np.concatenate(pxs), np.concatenate(kinds)
    res = {"encoder": a.encoder, "weights": a.weights, "minutes": a.minutes, "steps": step,
           "images_seen": step * a.batch, "test_objects": int(len(hit)),
           "accuracy": round(float(hit.mean()), 3)}
    res.update({f"acc_{k}": round(float(hit[kind == k].mean()), 3) for k in sorted(set(kind))})
    for b, (lo, hi) in BINS.items():
        res[f"acc_px_{b}"] = round(float(hit[(px >= lo) & (px < hi)].mean()), 3)
    label = a.label or (a.weights if a.weights in ("shipped", "none") else Path(a.weights).stem)
    out = Path(__file__).parent / f"supervised-{a.encoder}-{label}.json"
    out.write_text(json.dumps({**res, "log": log}, indent=1))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
