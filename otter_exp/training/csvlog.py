"""Training metrics to CSV with pandas.

Each row is appended and flushed to disk as it is written, so a crash loses at most the row being
written (its torn line is dropped on resume). On resume, rows logged after the checkpoint being resumed
are dropped first (the run will log them again), so that a resumed run's CSV equals an uninterrupted
run's.
"""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd

from otter_exp.runtime.appfiles import drop_torn_tail, read_csv
from otter_exp.runtime.rundir import atomic_write_text


class MetricsCSV:
    """Append-only metrics.csv; ``resume_step`` truncates rows logged after the resumed checkpoint."""

    def __init__(self, path: str | Path, resume_step: int = 0):
        self.path = Path(path)
        self.columns: list[str] | None = None
        if self.path.exists():
            drop_torn_tail(self.path)  # a kill while a row was written
        if self.path.exists() and self.path.stat().st_size > 0:
            old = read_csv(self.path, "remove it: the run logs its rows again from the resumed step "
                           "(earlier rows are lost)")
            if "step" not in old.columns:
                raise ValueError(f"{self.path} has no 'step' column: not a metrics file of this app")
            kept = old[old["step"] <= resume_step]
            atomic_write_text(self.path, kept.to_csv(index=False) if len(kept) else "")
            self.columns = list(old.columns) if len(kept) else None

    def write(self, row: dict) -> None:
        if self.columns is None:
            self.columns = list(row)
        df = pd.DataFrame([{c: row.get(c) for c in self.columns}], columns=self.columns)
        header = not self.path.exists() or self.path.stat().st_size == 0
        with open(self.path, "a") as f:
            df.to_csv(f, header=header, index=False)
            f.flush()
            os.fsync(f.fileno())

    def read(self) -> pd.DataFrame:
        return pd.read_csv(self.path)
