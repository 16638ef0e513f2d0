"""Device and precision choice: ``device=auto`` takes CUDA when present; ``precision=bf16`` autocasts."""

from __future__ import annotations

import contextlib
import functools
from pathlib import Path

import torch


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    if name == "auto":
        return torch.device(f"cuda:{local_rank}") if torch.cuda.is_available() else torch.device("cpu")
    dev = torch.device(name)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise RuntimeError(f"device={name!r} but CUDA is not available; use device=auto or cpu")
        if dev.index is None:
            dev = torch.device(f"cuda:{local_rank}")
    return dev


def autocast(device: torch.device, precision: str):
    """A context manager: bf16 autocast on the given device, or nothing for fp32."""
    if precision == "fp32":
        return contextlib.nullcontext()
    if precision == "bf16":
        return torch.autocast(device_type=device.type, dtype=torch.bfloat16)
    raise ValueError(f"precision={precision!r}: use fp32 or bf16")


@functools.cache
def _cpu_flags() -> frozenset[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:  # not Linux: no flags, so no native bf16 is assumed
        return frozenset()
    line = next((ln for ln in text.splitlines() if ln.startswith("flags")), "")
    return frozenset(line.partition(":")[2].split())


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` computes bf16 matrix products in hardware: CUDA with bf16 support, or a CPU
    with AVX512-BF16 or AMX-BF16. Elsewhere torch emulates bf16, slower than float32."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    return device.type == "cpu" and bool({"avx512_bf16", "amx_bf16"} & _cpu_flags())


PRECISION_SETTINGS = ("fp32", "bf16", "auto")  # what resolve_precision takes (and None)


def resolve_precision(precision: str | None, device: torch.device, setting: str = "precision") -> str:
    """"fp32" or "bf16" for a setting of fp32, bf16, auto (bf16 where ``native_bf16``) or None (fp32)."""
    if precision is None or precision == "fp32":
        return "fp32"
    if precision == "bf16":
        return "bf16"
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    raise ValueError(f"{setting}={precision!r}: use fp32, bf16 or auto")
