"""How much shape do the pixels hold at a render size? A supervised ceiling for the encoder's shape.

The embedded encoder reads shape poorly (zero-shot ~0.3, docs/encoder.md). Before paying for a bigger
image (every cached frame and policy step costs more) this asks whether the pixels would allow more:
it renders a corpus at each size (the pretraining corpus generator: primary, wrist, orbit and close
views), crops every visible object around its segmentation centroid (a window of ~2.2x the object's
pixel extent, resized to ``crop`` px, so each size is judged on its own pixels), trains a small CNN
to name the shape (6 classes) on 80% of the images and reports accuracy on the rest, per camera
kind and by object area. It is a lower bound on what a model could read (a small CNN, a few
thousand crops), measured the same way at every size.

    python -m analysis.pixel_shape --sizes 96,128 [--n 4000] [--steps 1500] [--out results/pixel_shape]
    python -m analysis.pixel_shape --corpus data_cache/pretrain/train --images 20000 --crop 16 --steps 8000 \
        --flips

The second form reads an already rendered corpus (the pretraining one: the encoder's own images) and
trains longer on more crops, with flips (``--width 2``: a wider, deeper reader), to ask how far the
ceiling moves with more data (results/pixel_shape: 0.83, 0.93 in the primary camera); every run writes
the confusion matrix next to the accuracies.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F
from torch import nn

from otter_exp.envs import catalog

SHAPES = tuple(catalog.SHAPES)
AREA_BINS = ((0, 40), (40, 100), (100, 10**9))  # visible object pixels


def object_crops(images: np.ndarray, records: list[dict], crop: int, min_px: int = 4):
    """(N, H, W, 3) uint8 images + their scene records -> crops (M, 3, crop, crop) float in [0, 1],
    shape labels (M,), image index (M,), camera kind (M,), object area in pixels (M,)."""
    xs, ys, index, kinds, areas = [], [], [], [], []
    for i, rec in enumerate(records):
        for o in rec["objects"]:
            if o["px"] < min_px:
                continue
            side = max(8, int(2.2 * np.sqrt(o["px"])))
            h = side // 2
            cx, cy = int(round(o["cx"])), int(round(o["cy"]))
            padded = np.pad(images[i], ((h, h), (h, h), (0, 0)))  # the window may leave the image
            win = torch.from_numpy(np.ascontiguousarray(padded[cy:cy + side, cx:cx + side]))  # (s, s, 3)
            win = win.permute(2, 0, 1)[None].float() / 255.0  # (1, 3, s, s)
            xs.append(F.interpolate(win, size=(crop, crop), mode="bilinear", align_corners=False)[0])
            ys.append(SHAPES.index(o["shape"]))
            index.append(i)
            kinds.append(rec["camera"]["kind"])
            areas.append(o["px"])
    if not xs:
        raise ValueError("no visible objects in the corpus")
    return torch.stack(xs), torch.tensor(ys), np.array(index), np.array(kinds), np.array(areas)


def small_cnn(classes: int = len(SHAPES), width: int = 1) -> nn.Module:
    """The 3-layer reader; ``width`` multiplies its channels (width 2 adds a fourth conv layer)."""
    c1, c2 = 32 * width, 64 * width
    deeper = [nn.Conv2d(c2, c2, 3, padding=1), nn.ReLU()] if width > 1 else []
    return nn.Sequential(
        nn.Conv2d(3, c1, 3, padding=1), nn.ReLU(),
        nn.Conv2d(c1, c2, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2),
        nn.Conv2d(c2, c2, 3, padding=1), nn.ReLU(), *deeper,
        nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(c2, classes),
    )


def fit_and_score(x: torch.Tensor, y: torch.Tensor, train: np.ndarray, steps: int, seed: int = 0,
                  batch: int = 128, lr: float = 2e-3, width: int = 1, flips: bool = False) -> np.ndarray:
    """Train small_cnn on the rows where ``train`` holds; -> predictions for the other rows.

    ``flips``: each training crop is mirrored left-right at random (a shape's class does not change)."""
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    net = small_cnn(width=width)
    opt = torch.optim.AdamW(net.parameters(), lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(steps, 1))
    xt, yt = x[torch.from_numpy(train)], y[torch.from_numpy(train)]
    for _ in range(steps):
        b = torch.randint(len(yt), (min(batch, len(yt)),), generator=gen)
        xb = xt[b]  # (b, 3, crop, crop)
        if flips:
            flip = torch.rand(len(b), generator=gen) < 0.5
            xb = torch.where(flip[:, None, None, None], xb.flip(-1), xb)
        loss = F.cross_entropy(net(xb), yt[b])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
    net.eval()
    with torch.no_grad():
        return torch.cat([net(c).argmax(1) for c in x[torch.from_numpy(~train)].split(512)]).numpy()


def score_size(path: str | Path, crop: int = 24, steps: int = 1500, seed: int = 0, images: int = 0,
               width: int = 1, flips: bool = False) -> dict:
    """Shape accuracy of the supervised CNN on one rendered corpus folder (its first ``images``
    images when > 0). The returned ``confusion`` is a list of rows (truth) over SHAPES (predicted)."""
    path = Path(path)
    pixels = np.load(path / "images.npy", mmap_mode="r")
    lines = (path / "scenes.jsonl").read_text().splitlines()
    if images > 0:
        if images > len(lines):
            raise ValueError(f"--images {images}: the corpus at {path} holds {len(lines)}")
        lines, pixels = lines[:images], pixels[:images]
    records = [json.loads(line) for line in lines]
    x, y, index, kinds, areas = object_crops(pixels, records, crop)
    train = index < int(0.8 * len(records))  # split by image: twins of a test image stay out of training
    t0 = time.perf_counter()
    pred = fit_and_score(x, y, train, steps, seed, width=width, flips=flips)
    truth = y.numpy()[~train]
    hit = pred == truth
    k, a = kinds[~train], areas[~train]
    out = {"image_size": int(pixels.shape[1]), "images": len(records), "crops": len(y),
           "test_crops": int((~train).sum()), "steps": steps, "width": width, "flips": flips,
           "seconds": round(time.perf_counter() - t0, 1), "accuracy": round(float(hit.mean()), 3)}
    for kind in sorted(set(k)):
        out[f"acc_{kind}"] = round(float(hit[k == kind].mean()), 3)
    for lo, hi in AREA_BINS:
        m = (a >= lo) & (a < hi)
        name = f"acc_area_{lo}_{hi if hi < 10**9 else 'up'}"
        out[name] = round(float(hit[m].mean()), 3) if m.any() else None
    conf = np.zeros((len(SHAPES), len(SHAPES)), dtype=int)
    np.add.at(conf, (truth, pred), 1)
    out["confusion"] = conf.tolist()
    return out


def main(argv: list[str] | None = None) -> int:
    from otter_exp.pretrain.corpus import generate

    p = argparse.ArgumentParser(prog="python -m analysis.pixel_shape", description=__doc__.split("\n")[0])
    p.add_argument("--sizes", default="96,128", help="comma-separated render sizes (px)")
    p.add_argument("--n", type=int, default=4000, help="images rendered per size (even)")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--crop", type=int, default=24)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--corpus", default=None, help="score this rendered corpus folder instead of rendering")
    p.add_argument("--images", type=int, default=0, help="with --corpus: its first N images (0: all)")
    p.add_argument("--width", type=int, default=1, help="CNN channel multiplier (2: wider and deeper)")
    p.add_argument("--flips", action="store_true", help="mirror training crops at random")
    p.add_argument("--work", default="data_cache/pixel_shape", help="where the corpora are rendered")
    p.add_argument("--out", default="results/pixel_shape")
    a = p.parse_args(argv)
    previous = torch.get_num_threads()
    torch.set_num_threads(a.threads)
    if a.corpus is not None and not (Path(a.corpus) / "scenes.jsonl").is_file():
        p.error(f"--corpus {a.corpus}: no scenes.jsonl there "
                "(python -m otter_exp.pretrain.corpus renders one)")
    rows = []
    try:
        if a.corpus is not None:
            folders = [Path(a.corpus)]
        else:
            folders = [Path(a.work) / f"s{size}-n{a.n}-seed{a.seed}" for size in
                       (int(s) for s in a.sizes.split(",") if s)]
        for folder in folders:
            if not (folder / "scenes.jsonl").is_file():  # the same scenes (seed) at every size
                size = int(folder.name.split("-")[0][1:])
                generate(folder, a.n, "train", seed=a.seed, size=size, progress=False)
            rows.append(score_size(folder, a.crop, a.steps, a.seed, a.images, a.width, a.flips))
            print(json.dumps(rows[-1]))
    finally:
        torch.set_num_threads(previous)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "confusion.json").write_text(json.dumps(
        {"shapes": list(SHAPES), "rows": [{"image_size": r["image_size"], "confusion": r["confusion"]}
                                          for r in rows]}, indent=1))
    df = pd.DataFrame([{k: v for k, v in r.items() if k != "confusion"} for r in rows])
    df.to_csv(out / "pixel_shape.csv", index=False)
    print(df.to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
