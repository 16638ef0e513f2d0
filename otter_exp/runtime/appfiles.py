"""Reading the app's own JSON and CSV files (run.json, products.json, status.json, state.json, eval
partial files, ...) so that a damaged one gives a message naming the file and the fix, never a bare
``JSONDecodeError`` or a pandas parser error.

Append-only CSVs (the eval partial file) may end in a torn line when a process was killed while writing
it: ``drop_torn_tail`` cuts the file back to its last complete line before it is read or appended to.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pandas as pd

_MISSING = object()


class AppFileError(RuntimeError):
    """One of the app's own files cannot be parsed; the message names it and what to do."""


def read_json(path: str | Path, fix: str, default: Any = _MISSING) -> Any:
    """The parsed JSON of ``path``; ``default`` when the file does not exist (if given).

    ``fix`` says what to do when the file is not valid JSON (e.g. "remove it: ... rebuilds it")."""
    path = Path(path)
    if default is not _MISSING and not path.is_file():
        return default
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise AppFileError(f"{path} is damaged (not valid JSON: {e}); {fix}") from e


def read_csv(path: str | Path, fix: str, **kw) -> pd.DataFrame:
    """``pd.read_csv`` of one of the app's files, a parse error turned into a message with ``fix``."""
    try:
        return pd.read_csv(path, **kw)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError) as e:
        raise AppFileError(f"{path} is damaged ({type(e).__name__}: {e}); {fix}") from e


def drop_torn_tail(path: str | Path) -> int:
    """Cut an append-only text file back to its last complete line (its last ``\\n``); -> bytes dropped.

    A row is written as one line ending in a newline, so a file that does not end in one was cut while
    a row was written: that row is dropped (the caller redoes it)."""
    path = Path(path)
    size = path.stat().st_size
    if size == 0:
        return 0
    with open(path, "rb+") as f:
        pos = size
        while pos > 0:
            step = min(pos, 1 << 16)
            f.seek(pos - step)
            block = f.read(step)
            nl = block.rfind(b"\n")
            if nl >= 0:
                keep = pos - step + nl + 1
                break
            pos -= step
        else:
            keep = 0
        if keep < size:
            f.truncate(keep)
            f.flush()
            os.fsync(f.fileno())
    return size - keep
