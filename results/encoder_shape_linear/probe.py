"""Is shape in the image tower at all? A linear probe on each object's pooled patch features.

The first 4000 images of the pretraining corpus (data_cache/pretrain/train), each object of >= 20 visible
pixels pooled over its coverage of the 12 x 12 patches (X_attn and X_value readouts), a linear softmax
probe (standardised features, Adam 500 steps, L2 1e-3) trained on a random 70% and tested on the rest,
accuracy by the object's visible pixels. Chance: 1/6; majority class ~0.19.

    python results/encoder_shape_linear/probe.py [--weights shipped|none|PATH] [--encoder emb_small]
"""

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from analysis.robot_pointing import load_encoder
from otter_exp.envs import catalog
from otter_exp.pretrain.data import Corpus
from otter_exp.pretrain.dense_targets import coverage
from otter_exp.pretrain.readout import patch_features, preprocess

BINS = {"20-60": (20, 60), "60-150": (60, 150), "150-400": (150, 400), "400+": (400, 10**9)}


def object_features(clip, corpus, n_images, readouts=("attn", "value")):
    grid, shapes = clip.visual.grid_size[0], list(catalog.SHAPES)
    feats, labels, px = {r: [] for r in readouts}, [], []
    for s in range(0, n_images, 100):
        ii = np.arange(s, min(s + 100, n_images))
        x = preprocess(torch.from_numpy(np.ascontiguousarray(corpus.images[ii])), clip)  # (B, 3, H, W)
        with torch.no_grad():
            fs = {r: patch_features(clip, x, r) for r in readouts}  # (B, N, D)
        for b, i in enumerate(ii):
            rec, seg = corpus.records[i], corpus.seg[i]
            for k, o in enumerate(rec["objects"]):
                if o["px"] < 20:
                    continue
                cov = torch.from_numpy(coverage(seg, [k], grid)[:, 0])  # (N,)
                for r in readouts:
                    feats[r].append((cov[:, None] * fs[r][b]).sum(0) / cov.sum())
                labels.append(shapes.index(o["shape"]))
                px.append(o["px"])
    return {r: torch.stack(v) for r, v in feats.items()}, torch.tensor(labels), np.array(px)


def probe(f, y, px, seed=0):
    f = (f - f.mean(0)) / (f.std(0) + 1e-6)
    perm = torch.randperm(len(y), generator=torch.Generator().manual_seed(seed))
    tr, te = perm[: int(0.7 * len(y))], perm[int(0.7 * len(y)):]
    w = torch.zeros(f.shape[1], int(y.max()) + 1, requires_grad=True)
    bias = torch.zeros(int(y.max()) + 1, requires_grad=True)
    opt = torch.optim.Adam([w, bias], lr=1e-2)
    for _ in range(500):
        loss = torch.nn.functional.cross_entropy(f[tr] @ w + bias, y[tr]) + 1e-3 * (w**2).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    ok = ((f[te] @ w + bias).argmax(1) == y[te]).numpy()
    p = px[te.numpy()]
    out = {b: round(float(ok[(p >= lo) & (p < hi)].mean()), 3) for b, (lo, hi) in BINS.items()}
    return {**out, "all": round(float(ok.mean()), 3), "n_test": int(len(te))}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--encoder", default="emb_small")
    ap.add_argument("--weights", default="shipped", help="shipped | none | a safetensors path")
    ap.add_argument("--images", type=int, default=4000)
    ap.add_argument("--label", default=None, help="name of the output JSON (default: from --weights)")
    a = ap.parse_args()
    torch.set_num_threads(1)
    clip, _, _, _ = load_encoder(a.encoder, None if a.weights == "shipped" else a.weights)
    clip.eval()
    feats, y, px = object_features(clip, Corpus("data_cache/pretrain/train"), a.images)
    res = {r: probe(f, y, px) for r, f in feats.items()}
    res["majority"] = round(float(np.bincount(y.numpy()).max() / len(y)), 3)
    label = a.label or (a.weights if a.weights in ("shipped", "none") else Path(a.weights).stem)
    out = Path(__file__).parent / f"probe-{a.encoder}-{label}.json"
    out.write_text(json.dumps({"encoder": a.encoder, "weights": a.weights, **res}, indent=1))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
