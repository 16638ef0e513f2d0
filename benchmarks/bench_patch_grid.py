"""What a finer patch grid costs the image encoder per policy step: the price of reading position
below one patch (docs/diagnosis.md, "How far can one patch go?").

    python -m benchmarks.bench_patch_grid [--model otter-emb-small-conv] [--grids 96/8,96/4,128/8,160/8]
                                          [--wrist 96/8] [--threads 1] [--repeats 40]

Each grid "SIZE/PATCH" is the model's architecture with that image size and patch size (a conv stem
gets one stride-2 convolution per halving of the patch, with the model's widths from the end), random
weights (speed does not depend on them), encoding the output the policy reads (X_attn patches) for the
two cameras of one step, batch 1, interleaved so that every grid sees the same machine load. Printed:
median wall and CPU ms per step, the ratio to the first grid, the token count and the one-patch
position floor on the table (cm, ``projection.patch_floor`` over a grid of object positions).
With ``--wrist SIZE/PATCH`` only the primary camera takes each grid and the wrist camera keeps that
one (the floor is the primary camera's, the one the localisation target reads).
"""

from __future__ import annotations

import argparse
import copy
import json
import tempfile
from pathlib import Path

import numpy as np
import torch

from benchmarks.common import load, machine, table, time_call

# object positions over the objects' area of the table (x +-0.125, y +-0.195 m), (625, 2)
_AXES = np.meshgrid(np.linspace(-0.12, 0.12, 25), np.linspace(-0.19, 0.19, 25))
FLOOR_POINTS = np.stack(_AXES, -1).reshape(-1, 2)


def parse_grids(text: str) -> list[tuple[int, int]]:
    out = []
    for g in text.split(","):
        try:
            size, patch = (int(v) for v in g.split("/"))
        except ValueError:
            raise SystemExit(f"--grids {g!r}: write SIZE/PATCH, e.g. 96/8") from None
        if size % patch or patch & (patch - 1):
            raise SystemExit(f"--grids {g}: the patch must be a power of two that divides the image size")
        out.append((size, patch))
    return out


def build(model: str, size: int, patch: int, workdir: Path):
    """``model``'s architecture at ``size`` px with ``patch``-px patches, random weights."""
    import open_clip
    from open_clip.factory import _MODEL_CONFIGS

    from otter_exp.models.embedded import ConvStem, register_model_configs, stem_spec

    register_model_configs()
    cfg = copy.deepcopy(_MODEL_CONFIGS[model])
    cfg["vision_cfg"].update(image_size=size, patch_size=patch)
    name = f"bench-grid-{size}-{patch}"
    (workdir / f"{name}.json").write_text(json.dumps(cfg))
    open_clip.add_model_config(workdir)
    clip = open_clip.create_model(name, pretrained=None)
    spec = stem_spec(model)
    if spec is not None:
        halvings = patch.bit_length() - 1
        channels = list(spec["channels"])[-halvings:] if halvings <= len(spec["channels"]) else (
            [spec["channels"][0]] * (halvings - len(spec["channels"])) + list(spec["channels"]))
        clip.visual.conv1 = ConvStem(cfg["vision_cfg"]["width"], patch, channels)
    return clip.eval()


def main(argv: list[str] | None = None) -> list[dict]:
    from otter_exp.envs.scene_model import PRIMARY_PLACEMENTS
    from otter_exp.pretrain.readout import patch_features
    from otter_exp.projection import patch_floor

    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_patch_grid",
                                description=__doc__.split("\n")[0])
    p.add_argument("--model", default="otter-emb-small-conv")
    p.add_argument("--grids", default="96/8,96/4,128/8,160/8")
    p.add_argument("--wrist", default=None,
                   help="SIZE/PATCH of the wrist camera, kept fixed (default: both cameras take each grid)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=40)
    p.add_argument("--rounds", type=int, default=3,
                   help="interleaved rounds; each grid reports the median of its rounds")
    a = p.parse_args(argv)
    grids = parse_grids(a.grids)
    wrist = parse_grids(a.wrist)[0] if a.wrist else None
    torch.set_num_threads(a.threads)
    cam = PRIMARY_PLACEMENTS["default"]
    pts = np.column_stack([FLOOR_POINTS, np.full(len(FLOOR_POINTS), 0.02)])
    with tempfile.TemporaryDirectory() as tmp:
        models = {g: build(a.model, *g, Path(tmp)) for g in {*grids, *([wrist] if wrist else [])}}
    cams = 1 if wrist else 2
    inputs = {g: torch.randn(cams, 3, g[0], g[0]) for g in grids}  # (cameras, 3, H, W)
    wrist_x = torch.randn(1, 3, wrist[0], wrist[0]) if wrist else None  # (1, 3, H, W)

    def step(g):
        out = patch_features(models[g], inputs[g], "attn")
        return (out, patch_features(models[wrist], wrist_x, "attn")) if wrist else out

    times: dict = {g: [] for g in grids}
    with torch.no_grad():
        for _ in range(a.rounds):
            for g in grids:
                times[g].append(time_call(lambda g=g: step(g), a.repeats))
    rows = []
    for g in grids:
        wall = float(np.median([t["median_ms"] for t in times[g]]))
        cpu = float(np.median([t["cpu_median_ms"] for t in times[g]]))
        floor_cm = float(patch_floor(cam, pts, *g).mean() * 100)
        rows.append({"grid": f"{g[0]}/{g[1]}", "tokens": (g[0] // g[1]) ** 2, "ms/step": round(wall, 2),
                     "cpu ms": round(cpu, 2), "floor cm": round(floor_cm, 2)})
    for r in rows:
        r["x first (cpu)"] = round(r["cpu ms"] / rows[0]["cpu ms"], 2)
    what = f"the primary camera at each grid + the wrist at {a.wrist}" if wrist else "2 cameras"
    print(f"{a.model}, X_attn patches of {what}, batch 1; {machine()}; {load()}")
    print(table(rows, list(rows[0])))
    return rows


if __name__ == "__main__":
    main()
