"""Synthetic demo episodes: exercise the dataset format (and downstream samplers) without the simulator."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from otter_exp import geometry
from otter_exp.data.format import VEC_DIM


def synthetic_episode(
    rng: np.random.Generator,
    *,
    length: int,
    cameras: Iterable[str],
    image_size: int,
    task: str = "synthetic",
    suite: str = "synthetic",
    instruction: str = "move somewhere",
) -> dict[str, Any]:
    """A kinematically consistent random episode: each step's target becomes the next step's pose.

    So ``proprio[t + 1][:9] == target[t][:9]`` (up to float32), which lets sampler tests check chunk
    labels exactly. Images are random noise.
    """
    ee = np.zeros((length + 1, VEC_DIM))
    pos = rng.uniform(-0.2, 0.2, 3)
    rot = geometry.rot6d_to_matrix(rng.normal(size=6))
    ee[0] = np.concatenate([pos, geometry.matrix_to_rot6d(rot), [1.0]])
    for t in range(length):
        d_rot = geometry.rot6d_to_matrix(np.array([1, 0, 0, 0, 1, 0]) + rng.normal(scale=0.05, size=6))
        delta = np.concatenate([rng.normal(scale=0.01, size=3), geometry.matrix_to_rot6d(d_rot),
                                [float(rng.random() < 0.5)]])
        ee[t + 1] = geometry.absolute_target(ee[t], delta)
    proprio = ee[:-1].astype(np.float32)  # (T, 10)
    target = ee[1:].astype(np.float32)  # (T, 10)
    action = geometry.delta_action(ee[:-1], ee[1:]).astype(np.float32)  # (T, 10)
    pixels = {c: rng.integers(0, 256, (length, image_size, image_size, 3), dtype=np.uint8) for c in cameras}
    return {
        "pixels": pixels, "proprio": proprio, "action": action, "target": target, "task": task,
        "suite": suite, "instruction": instruction, "score": 1.0, "success": True,
    }
