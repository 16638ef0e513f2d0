"""Figure output shared by the analysis scripts: every figure is written as PNG and PDF."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def save_figure(fig, out: Path, stem: str, dpi: int = 150) -> Path:
    """Write ``<out>/<stem>.png`` and ``.pdf``, close the figure, return the PNG's path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for ext in ("png", "pdf"):
        fig.savefig(out / f"{stem}.{ext}", dpi=dpi)
    plt.close(fig)
    return out / f"{stem}.png"
