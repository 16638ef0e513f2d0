"""Reading batches: dicts with tuple or nested keys and TensorDicts alike."""

from __future__ import annotations

from typing import Any


def lookup(batch: Any, key: str | tuple[str, ...], default: Any = None) -> Any:
    """batch[key] for dicts (flat tuple keys or nested) and TensorDicts; ``default`` when absent."""
    try:
        return batch[key]
    except (KeyError, TypeError):
        pass
    if isinstance(key, tuple):
        node = batch
        for part in key:
            try:
                node = node[part]
            except (KeyError, TypeError):
                return default
        return node
    return default


def as_strings(x: Any) -> list[str]:
    """Instructions as a list of str from a str, a list, or a TensorDict non-tensor stack."""
    if isinstance(x, str):
        return [x]
    if hasattr(x, "tolist"):
        x = x.tolist()
    if not all(isinstance(s, str) for s in x):
        raise TypeError("instructions must be strings")
    return list(x)
