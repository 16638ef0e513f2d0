"""Write and read ``OtterPolicy.checkpoint_state()`` dicts as torch files or safetensors.

Both keep to plain tensors and strings, so ``torch.load(weights_only=True)`` (torch's default) reads
the torch form, and the safetensors form keeps the JSON fields in its string metadata.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

META_KEYS = ("format", "arch", "encoder")


def save_state(state: dict[str, Any], path: str | Path) -> None:
    path = Path(path)
    if path.suffix == ".safetensors":
        from safetensors.torch import save_file

        save_file(dict(state["weights"]), str(path), metadata={k: state[k] for k in META_KEYS})
    else:
        torch.save(state, path)


def load_state(path: str | Path, device: str = "cpu") -> dict[str, Any]:
    path = Path(path)
    if path.suffix == ".safetensors":
        from safetensors import safe_open

        with safe_open(str(path), framework="pt", device=device) as f:
            meta = f.metadata() or {}
            weights = {k: f.get_tensor(k) for k in f.keys()}
        missing = [k for k in META_KEYS if k not in meta]
        if missing:
            raise ValueError(f"{path} lacks OTTER checkpoint metadata {missing}")
        return {**{k: meta[k] for k in META_KEYS}, "weights": weights}
    return torch.load(path, map_location=device, weights_only=True)
