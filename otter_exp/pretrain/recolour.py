"""Objects repainted in hues the catalog never names: shape without colour as a cue.

Why: every encoder so far reads a held-out colour-shape combination as the nearest shape the corpus
shows in that colour (orange cylinder -> cube 11/12, green ellipsoid -> sphere 10/10; docs/encoder.md,
"What the held-out combinations are read as"). In the corpus each colour comes with a fixed set of
shapes, so the image features learn shape jointly with colour, and four fresh draws of the same world
left the held-out figure at 0.13. Repainting the objects of an image in random hues that are none of
the catalog's colours shows every shape in colours that predict nothing, and never renders a held-out
pair: a repainted object is at least ``MIN_CATALOG_DIST`` (RGB) away from every named colour.

How: MuJoCo's headlight makes a pixel roughly albedo x shading plus a little specular. Each object
pixel's shading is the least-squares scalar s of pixel ~ s * albedo; the repainted pixel is
s * new_albedo plus the residual (pixel - s * albedo), which keeps highlights and edges.
"""

from __future__ import annotations

import colorsys

import numpy as np

from otter_exp.envs import catalog

# every named albedo: the object colours and the container colours (a repainted object must not
# pass for a black bowl's colour either)
NAMED_RGB = np.array([c[:3] for c in (*catalog.COLORS.values(), *catalog.CONTAINER_COLORS.values())])
MIN_CATALOG_DIST = 0.3  # RGB distance from the nearest named colour; catalog colours are 0.2-1.4 apart
SATURATION, VALUE = (0.35, 1.0), (0.35, 1.0)  # HSV ranges drawn from


def catalog_distance(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) colours in [0, 1] -> (...,) RGB distance to the nearest named catalog colour."""
    d = np.linalg.norm(np.asarray(rgb, dtype=np.float64)[..., None, :] - NAMED_RGB, axis=-1)
    return d.min(-1)


def off_catalog_colour(rng: np.random.Generator, min_dist: float = MIN_CATALOG_DIST) -> np.ndarray:
    """(3,) an albedo in [0, 1] at least ``min_dist`` from every named colour (rejection sampling)."""
    for _ in range(1000):
        h, s, v = rng.random(), rng.uniform(*SATURATION), rng.uniform(*VALUE)
        rgb = np.array(colorsys.hsv_to_rgb(h, s, v))
        if catalog_distance(rgb) >= min_dist:
            return rgb
    raise RuntimeError(f"no colour {min_dist} away from the catalog in 1000 draws: lower min_dist")


def recolour(image: np.ndarray, seg: np.ndarray, objects: list[dict], rng: np.random.Generator) -> np.ndarray:
    """Repaint every visible object of ``image`` (H, W, 3) uint8 in its own off-catalog hue.

    seg (H, W): object i's pixels hold code i (corpus.py); ``objects`` the scene record's objects, whose
    ``color`` names the albedo they were rendered with. Returns a new uint8 image; the rest is untouched."""
    if image.shape[:2] != seg.shape:
        raise ValueError(f"image {image.shape} and seg {seg.shape} differ in size")
    out = image.astype(np.float32) / 255.0  # (H, W, 3)
    for k, o in enumerate(objects):
        mask = seg == k  # (H, W)
        if not mask.any():
            continue
        albedo = np.asarray(catalog.COLORS[o["color"]][:3], dtype=np.float32)  # (3,)
        px = out[mask]  # (M, 3)
        shade = (px @ albedo) / float(albedo @ albedo)  # (M,) least-squares shading
        residual = px - shade[:, None] * albedo  # (M, 3)
        new = off_catalog_colour(rng).astype(np.float32)
        out[mask] = shade[:, None] * new + residual
    return (np.clip(out, 0, 1) * 255).round().astype(np.uint8)
