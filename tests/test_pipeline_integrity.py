"""Damaged products and files on the tiny app: never reused silently, always an error naming the file
and the fix (each test damages a copy, so the session's tiny run stays intact)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from otter_exp import pipeline
from otter_exp.runtime.appfiles import AppFileError
from otter_exp.runtime.integrity import IntegrityError, file_digest
from tests.conftest import TINY
from tests.conftest import compose_config as compose


def _copy(tiny_run, tmp_path, *names):
    root = tiny_run[0]
    for name in names:
        shutil.copytree(root / name, tmp_path / name)
    return root


def _flip(f: Path, offset: int) -> None:
    b = bytearray(f.read_bytes())
    b[offset] ^= 0xFF
    f.write_bytes(bytes(b))


@pytest.mark.parametrize("record", ["products", "state"])
def test_eval_refuses_final_weights_with_flipped_bytes(tiny_run, tmp_path, record, logged):
    """The hash training recorded in products.json, and the one in the checkpoint's state.json (when
    products.json has none), are compared with the weights eval loads."""
    root = _copy(tiny_run, tmp_path, "run")
    run = tmp_path / "run"
    products = json.loads((run / "products.json").read_text())
    weights = Path(products["train"]["checkpoint"].replace(str(root), str(tmp_path))) / "weights.safetensors"
    _flip(weights, weights.stat().st_size - 100)  # tensor data, not the header: it still parses
    if record == "state":
        del products["train"]
        (run / "products.json").write_text(json.dumps(products))
    cfg = compose([*TINY, f"out_dir={run}", f"data_root={root / 'data'}", "stage=eval"])
    with pytest.raises(IntegrityError, match=rf"{weights}.*delete .*step_0000006 and rerun with stage=train"):
        pipeline.run(cfg)
    assert json.loads((run / "status.json").read_text())["state"] == "failed"
    if record == "products":  # the fix works: training redoes steps 4-6 from the kept step-3 checkpoint
        shutil.rmtree(weights.parent)
        logged()
        pipeline.run(compose([*TINY, f"out_dir={run}", f"data_root={root / 'data'}", "stage=train"]))
        assert f"resumed from {run / 'checkpoints' / 'step_0000003'} (step 3/6)" in logged()
        products = json.loads((run / "products.json").read_text())
        assert products["train"]["weights"] == file_digest(weights, n=16) and products["train"]["step"] == 6


def test_damaged_dataset_is_refused_on_adoption_and_on_reuse(tiny_run, tmp_path, logged):
    """Finite garbage in a memmap: a new run adopting the dataset verifies it in full; the run that
    adopted it before notices the changed file (its stamp) and verifies again."""
    _copy(tiny_run, tmp_path, "data")
    data = tmp_path / "data"
    args = [*TINY, f"data_root={data}", "stage=collect"]
    logged()
    pipeline.run(compose([*args, f"out_dir={tmp_path / 'a'}"]))  # adopts the intact copy: reads it all
    assert re.search(r"collect: dataset .*: verified \d+ files", logged())
    pipeline.run(compose([*args, f"out_dir={tmp_path / 'a'}"]))  # unchanged: the stamps suffice
    assert "verified" not in logged()
    ds_path = Path(json.loads((tmp_path / "a" / "products.json").read_text())["collect"]["path"])
    action = ds_path / "td" / "action.memmap"
    a = np.fromfile(action, dtype=np.float32)
    a[5] += 0.25  # plausible, finite, and wrong
    a.tofile(action)
    for run in ("a", "b"):
        with pytest.raises(IntegrityError, match=rf"{action}.*delete {ds_path} and rerun this command"):
            pipeline.run(compose([*args, f"out_dir={tmp_path / run}"]))


def test_zeroed_cached_features_are_refused_naming_the_cache(tiny_run, tmp_path):
    """Cached features carry sha256 digests: zeroed arrays (size intact) are refused, not rebuilt
    (the cache is shared by runs; it is removed by hand, then rebuilt by the next run)."""
    _copy(tiny_run, tmp_path, "data")
    data = tmp_path / "data"
    cache = next((data / "features").iterdir())
    f = next((cache / "td" / "patches").glob("*.memmap"))
    f.write_bytes(bytes(f.stat().st_size))
    cfg = compose([*TINY, f"out_dir={tmp_path / 'run'}", f"data_root={data}", "stage=cache"])
    with pytest.raises(IntegrityError, match=rf"feature cache .*{f}.*delete {cache} and rerun"):
        pipeline.run(cfg)
    shutil.rmtree(cache)
    pipeline.run(cfg)  # the fix works: the cache is encoded again
    assert f.is_file()


@pytest.mark.parametrize("name,match", [
    ("run.json", r"run\.json is damaged .*choose another out_dir"),
    ("products.json", r"products\.json is damaged .*remove it and rerun"),
    ("checkpoints/latest.json", r"latest\.json is damaged .*stage=train"),
    ("checkpoints/step_0000006/state.json", r"state\.json is damaged .*delete .*step_0000006"),
])
def test_broken_run_files_give_a_message_naming_the_file_and_fix(tiny_run, tmp_path, name, match):
    root = _copy(tiny_run, tmp_path, "run")
    f = tmp_path / "run" / name
    f.write_text(f.read_text()[:-7])  # torn JSON
    cfg = compose([*TINY, f"out_dir={tmp_path / 'run'}", f"data_root={root / 'data'}", "stage=eval"])
    with pytest.raises((AppFileError, IntegrityError, pipeline.PipelineError), match=match):
        pipeline.run(cfg)
