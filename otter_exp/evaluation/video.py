"""Episode videos: GIFs written with PIL (no extra dependency); MP4 only where PyAV is installed."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def side_by_side(frames: dict[str, np.ndarray]) -> np.ndarray:
    """cam -> (T, H, W, 3) uint8, all cameras concatenated along the width in sorted order."""
    return np.concatenate([frames[c] for c in sorted(frames)], axis=2)


def write_video(path: str | Path, frames: np.ndarray, fps: float = 10.0, fmt: str = "gif") -> Path:
    """frames (T, H, W, 3) uint8 -> ``path`` (suffix set from ``fmt``), written atomically."""
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or len(frames) == 0:
        raise ValueError(f"frames must be uint8 (T, H, W, 3), T >= 1; got {frames.dtype} {frames.shape}")
    path = Path(path).with_suffix(f".{fmt}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    if fmt == "gif":
        from PIL import Image

        imgs = [Image.fromarray(f) for f in frames]
        imgs[0].save(tmp, save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)
    elif fmt == "mp4":
        try:
            import av  # noqa: F401
        except ImportError as e:
            raise RuntimeError("eval.video_format=mp4 needs PyAV (pip install av); use gif") from e
        import torch
        from torchvision.io import write_video as tv_write

        tv_write(str(tmp), torch.from_numpy(frames), fps=fps)
    else:
        raise ValueError(f"video format {fmt!r}: use gif or mp4")
    os.replace(tmp, path)
    return path
