"""Batches of (images, captions, positive matrix) drawn from a rendered corpus.

Why batches of twin pairs: both renders of a pair land in the same batch, so a caption naming the
object that differs between them has a hard negative right next to its positive. Captions are
sampled afresh each time an image is drawn, so every epoch sees new phrasings.

Why object crops (``p_crop``): in most views an object spans about one patch, too few pixels per
patch for shape to be learned. A share of the groups is zoomed on one object (a square of
``crop_px`` pixels around it, resized back to the model's size; the twin gets the same box), so the
same objects are also seen spanning several patches. The crop's scene record is recomputed from the
segmentation (visible pixels and centroids in the crop), containers, drawer and gripper included.

Why repainted copies (``n_recolour``): a few images of each batch are also given with every object in
an off-catalog hue (recolour.py), for a shape term that colour cannot answer.

Why the segmentation travels with the batch (``grid`` set): the dense objective (dense_targets.py,
loss.py) supervises every patch with the entity that covers it, and the tokens of a real
instruction with the patches Eq. 4 should select.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from otter_exp.envs import catalog
from otter_exp.pretrain.captions import LEVEL_P, MIN_PX, positive_matrix, sample_caption
from otter_exp.pretrain.corpus import CONTAINER_SEG, DENSE_MIN_VERSION, DRAWER_SEG, GRIPPER_SEG, load_records
from otter_exp.pretrain.dense_targets import build_targets
from otter_exp.pretrain.recolour import recolour


class Corpus:
    """A rendered corpus folder: images memmap (N, H, W, 3) uint8, seg memmap, scene records."""

    def __init__(self, path: str | Path):
        path = Path(path)
        for name in ("images.npy", "seg.npy", "scenes.jsonl"):
            if not (path / name).exists():
                raise FileNotFoundError(
                    f"{path / name} missing; render the corpus with `python -m otter_exp.pretrain.corpus "
                    f"--out {path} ...`"
                )
        self.path = path
        self.images = np.load(path / "images.npy", mmap_mode="r")
        self.seg = np.load(path / "seg.npy", mmap_mode="r")
        self.records = load_records(path)
        if len(self.records) != len(self.images):
            raise ValueError(f"{path}: {len(self.records)} records for {len(self.images)} images")
        meta = path / "meta.json"
        self.version = json.loads(meta.read_text()).get("corpus_version", 1) if meta.exists() else 1

    def require_dense(self) -> None:
        """Refuse a corpus whose segmentation covers objects only (rendered before version 2)."""
        if self.version < DENSE_MIN_VERSION:
            raise ValueError(
                f"{self.path} is corpus version {self.version}: its segmentation lacks containers, "
                f"drawer and gripper; render it again with `python -m otter_exp.pretrain.corpus "
                f"--out {self.path} ...` (or delete it and rerun pretrain_encoder)"
            )

    def __len__(self) -> int:
        return len(self.images)

    @property
    def image_size(self) -> int:
        return int(self.images.shape[1])


class BatchSampler:
    """Endless batches; groups (a scene and its twin) are drawn without replacement per epoch."""

    def __init__(
        self,
        corpus: Corpus,
        batch_size: int,
        seed: int = 0,
        p_single: float = 0.55,
        p_crop: float = 0.0,
        crop_px: tuple[int, int] | None = None,
        p_focus: float = 0.5,
        level_p: tuple[float, ...] = LEVEL_P,
        grid: int | None = None,
        words=None,
        n_recolour: int = 0,
    ):
        if batch_size < 2 or batch_size % 2:
            raise ValueError(f"batch_size={batch_size} must be even and >= 2")
        if not 0 <= n_recolour <= batch_size:
            raise ValueError(f"n_recolour={n_recolour} must lie in [0, batch_size={batch_size}]")
        self.n_recolour = n_recolour
        self.corpus, self.batch_size, self.p_single = corpus, batch_size, p_single
        # 40-72 px at 96 px: the same share of the image at any size
        self.p_crop = p_crop
        self.crop_px = crop_px or tuple(round(v * corpus.image_size / 96) for v in (40, 72))
        self.p_focus, self.level_p = p_focus, tuple(level_p)
        self.grid, self.words = grid, words or (lambda t: t.lower().split())
        if grid is not None:
            corpus.require_dense()
        self.rng = np.random.default_rng(seed)
        groups: dict[int, list[int]] = {}
        for r in corpus.records:
            groups.setdefault(r.get("group", r["i"]), []).append(r["i"])
        self.groups = list(groups.values())
        self._order: list[int] = []
        self.epoch = 0

    def _next_groups(self) -> list[list[int]]:
        out, n = [], 0
        while n < self.batch_size:
            if not self._order:
                self._order = list(self.rng.permutation(len(self.groups)))
                self.epoch += 1
            g = self.groups[self._order.pop()]
            out.append(g[: self.batch_size - n])
            n += len(out[-1])
        return out

    def _crop_box(self, rec: dict) -> tuple[int, int, int] | None:
        """(top, left, side) of a square around one visible object (the twin's changed one half of
        the time), or None when nothing is visible enough to zoom on."""
        vis = [k for k, o in enumerate(rec["objects"]) if o["px"] >= 4 * MIN_PX]
        if not vis:
            return None
        focus = rec.get("changed", -1)
        k = focus if focus in vis and self.rng.random() < 0.5 else int(self.rng.choice(vis))
        o, size = rec["objects"][k], self.corpus.image_size
        side = int(self.rng.integers(self.crop_px[0], self.crop_px[1] + 1))
        jitter = self.rng.uniform(-0.25, 0.25, size=2) * side
        top = int(np.clip(round(o["cy"] + jitter[1] - side / 2), 0, size - side))
        left = int(np.clip(round(o["cx"] + jitter[0] - side / 2), 0, size - side))
        return top, left, side

    @staticmethod
    def _crop(image: np.ndarray, seg: np.ndarray, rec: dict, box: tuple[int, int, int]):
        """Zoom an image (H, W, 3), its seg (H, W) and record onto ``box``, back to H x W."""
        top, left, side = box
        size = image.shape[0]
        img = torch.from_numpy(np.ascontiguousarray(image[top : top + side, left : left + side]))
        img = F.interpolate(img.permute(2, 0, 1)[None].float(), size=(size, size), mode="bilinear")
        img = img[0].permute(1, 2, 0).round().clamp(0, 255).to(torch.uint8).numpy()  # (H, W, 3)
        rows = (np.arange(size) * side // size) + top
        cols = (np.arange(size) * side // size) + left
        sg = seg[np.ix_(rows, cols)]  # nearest, (H, W)
        objs = []
        for k, o in enumerate(rec["objects"]):
            ys, xs = np.nonzero(sg == k)
            cx, cy = (float(xs.mean()), float(ys.mean())) if len(xs) else (-1.0, -1.0)
            objs.append({**o, "px": len(xs), "cx": cx, "cy": cy})

        def region(code: int) -> dict:
            ys, xs = np.nonzero(sg == code)
            cx, cy = (float(xs.mean()), float(ys.mean())) if len(xs) else (-1.0, -1.0)
            return {"px": len(xs), "cx": cx, "cy": cy}

        conts = []
        for j, c in enumerate(rec.get("containers", [])):
            r = region(CONTAINER_SEG + j)
            conts.append({**c, **r, "visible": bool(c.get("visible")) and r["px"] >= MIN_PX})
        drawer = rec.get("drawer")
        if drawer:
            r = region(DRAWER_SEG)
            drawer = {**drawer, **r, "visible": bool(drawer.get("visible")) and r["px"] >= MIN_PX}
        new = {k: v for k, v in rec.items() if k != "_keys"}
        new.update(objects=objs, containers=conts, drawer=drawer, crop=[top, left, side])
        if "gripper" in rec:
            new["gripper"] = region(GRIPPER_SEG)
        return img, new, sg

    def sample(self) -> dict:
        """{"images": uint8 (B, H, W, 3), "captions": list[str], "positive": bool (B, B), "index"},
        with ``grid`` set "dense": the DenseTargets of the batch, and with ``n_recolour`` set
        "recolour": {"images": uint8 (R, H, W, 3) repainted copies of batch rows "rows" (R,), and
        "shapes": bool (R, S), the shapes visible in each}."""
        groups = self._next_groups()
        idx = np.array([i for g in groups for i in g])
        recs = [self.corpus.records[i] for i in idx]
        order = np.argsort(idx)  # memmap reads in increasing order
        images = np.empty((len(idx), *self.corpus.images.shape[1:]), dtype=np.uint8)
        images[order] = self.corpus.images[idx[order]]
        segs = np.empty((len(idx), *self.corpus.seg.shape[1:]), dtype=np.int8)  # (B, H, W)
        segs[order] = self.corpus.seg[idx[order]]
        if self.p_crop > 0:
            a = 0
            for g in groups:
                box = self._crop_box(recs[a]) if self.rng.random() < self.p_crop else None
                for j in range(a, a + len(g)) if box else ():
                    images[j], recs[j], segs[j] = self._crop(images[j], segs[j], recs[j], box)
                a += len(g)
        caps = [
            sample_caption(r, self.rng, r.get("changed", -1), self.p_single, self.p_focus, self.level_p)
            for r in recs
        ]
        pos = positive_matrix(recs, [q for _, q in caps], own=list(range(len(idx))))
        out = {
            "images": torch.from_numpy(images),
            "captions": [t for t, _ in caps],
            "positive": torch.from_numpy(pos),
            "index": idx,
        }
        if self.grid is not None:
            focus = [r.get("changed", -1) for r in recs]
            out["dense"] = build_targets(segs, recs, self.grid, self.rng, self.words, focus)
        if self.n_recolour:
            out["recolour"] = self._recoloured(images, segs, recs)
        return out

    def _recoloured(self, images: np.ndarray, segs: np.ndarray, recs: list[dict]) -> dict:
        """Repainted copies of ``n_recolour`` random rows (drawn after everything else, so a sampler
        without them draws the same batches as before)."""
        rows = np.sort(self.rng.choice(len(images), self.n_recolour, replace=False))
        shapes = list(catalog.SHAPES)  # the order of dense_targets.SHAPE_TEXTS
        present = np.zeros((len(rows), len(shapes)), dtype=bool)  # (R, S)
        for a, j in enumerate(rows):
            for o in recs[j]["objects"]:
                present[a, shapes.index(o["shape"])] |= o["px"] >= MIN_PX
        repainted = np.stack([recolour(images[j], segs[j], recs[j]["objects"], self.rng) for j in rows])
        return {
            "images": torch.from_numpy(repainted),  # (R, H, W, 3)
            "rows": torch.from_numpy(rows),  # (R,)
            "shapes": torch.from_numpy(present),  # (R, S)
        }
