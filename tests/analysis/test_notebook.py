"""The walkthrough notebook executes end to end on a small run folder."""

from __future__ import annotations

import os

import nbformat
from nbclient import NotebookClient

from tests.analysis.test_tables import fake_run
from tests.conftest import REPO


def test_walkthrough_executes(compose, tmp_path, monkeypatch):
    fake_run(compose, tmp_path, ["variant=otter"], {"train": [1, 0, 1], "unseen": [0, 1, 1]})
    fake_run(compose, tmp_path, ["variant=dfp"], {"train": [1, 1, 0], "unseen": [0, 0, 1]})
    fake_run(compose, tmp_path, ["variant=no_fe"], {}, state="failed")
    monkeypatch.setenv("OTTER_RUNS", str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    nb = nbformat.read(REPO / "analysis" / "walkthrough.ipynb", as_version=4)
    NotebookClient(
        nb, timeout=120, kernel_name="python3", resources={"metadata": {"path": str(REPO)}}
    ).execute()
    outputs = {i: c.get("outputs", []) for i, c in enumerate(nb.cells) if c.cell_type == "code"}
    text = "\n".join(str(o.get("data", {}).get("text/plain", "")) for outs in outputs.values() for o in outs)
    assert "failed" in text  # the failed run is listed
    assert "OTTER" in text and "DFP-OTTER" in text  # the table rows
    last = [o for o in nb.cells[-1]["outputs"] if o.get("output_type") == "execute_result"]
    assert last and last[0]["data"]["text/plain"] == "2"  # two training curves drawn


def test_walkthrough_reads_the_committed_results_from_any_directory(tmp_path, monkeypatch):
    """No OTTER_RUNS, no PYTHONPATH, a working directory outside the repository: the notebook finds the
    installed analysis package and the committed results/single_primitive."""
    monkeypatch.delenv("OTTER_RUNS", raising=False)
    monkeypatch.delenv("PYTHONPATH", raising=False)
    nb = nbformat.read(REPO / "analysis" / "walkthrough.ipynb", as_version=4)
    NotebookClient(
        nb, timeout=180, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    text = "\n".join(str(o.get("data", {}).get("text/plain", "")) for c in nb.cells if c.cell_type == "code"
                     for o in c.get("outputs", []))
    assert "OTTER-L" in text and "DFP-OTTER" in text
