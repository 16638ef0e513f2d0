"""Full disks: an error naming the folder and the fix (never SIGBUS), the first error reported, partial
products removed, status "failed" with the reason. Simulated ENOSPC everywhere; a real small tmpfs
where this runs as root."""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import pytest

from otter_exp.data import collect as C
from otter_exp.data.cache import build_cache
from otter_exp.data.dataset import STAGING_PREFIX, DatasetWriter, synthetic_episode
from otter_exp.runtime import diskspace
from otter_exp.runtime.diskspace import DiskFullError
from tests.data.test_collect import KW, _cfg, fake_factory
from tests.training.fakes import FakeEncoder, synthetic_dataset


def _enospc(*_a, **_k):
    raise OSError(errno.ENOSPC, "No space left on device")


def _cache(ds, root):
    return build_cache(FakeEncoder(), ds, root=root, encoder_name="fake", readout="value", views=1,
                       augment=None, progress=False, log=lambda *_: None)


def test_cache_memmaps_are_allocated_first_so_a_full_disk_is_an_error(tmp_path, monkeypatch):
    ds = synthetic_dataset(tmp_path / "ds", episodes=2, length=5)
    monkeypatch.setattr(os, "posix_fallocate", _enospc)
    with pytest.raises(DiskFullError, match="disk full while writing the feature cache") as err:
        _cache(ds, tmp_path / "root")
    assert err.value.errno == errno.ENOSPC and "data_root" in str(err.value)
    assert not any((tmp_path / "root" / "features").glob("fake-*"))  # the partial cache is removed
    monkeypatch.undo()
    assert _cache(ds, tmp_path / "root").patches["primary"].shape[0] == len(ds)  # then it builds


def test_cache_refuses_before_writing_when_it_does_not_fit(tmp_path, monkeypatch):
    ds = synthetic_dataset(tmp_path / "ds", episodes=2, length=5)
    monkeypatch.setattr(diskspace, "free_bytes", lambda path: 100)
    with pytest.raises(DiskFullError, match=r"the feature cache \(4 arrays\) needs .* GiB under .* free"):
        _cache(ds, tmp_path / "root")


class _FullFile:
    """A file on a full disk: writes fail, and so does the flush when it is closed."""

    def __init__(self, f):
        self.f, self.closed = f, False

    def write(self, b):
        raise OSError(errno.ENOSPC, "No space left on device (write)")

    def close(self):
        self.closed = True
        self.f.close()
        raise OSError(errno.ENOSPC, "No space left on device (close)")


def test_dataset_writer_reports_the_first_error_and_removes_its_staging_folder(tmp_path):
    import numpy as np

    with pytest.raises(OSError, match=r"\(write\)") as err:
        with DatasetWriter(tmp_path / "ds", cameras=["primary"], image_size=8) as w:
            w._files = {k: _FullFile(f) for k, f in w._files.items()}
            w.add_episode(synthetic_episode(np.random.default_rng(0), length=3, cameras=["primary"],
                                            image_size=8))
    assert err.value.__context__ is None  # not raised while handling another error
    assert not list(tmp_path.iterdir())  # no staging folder


def test_collection_on_a_full_disk_says_so_and_leaves_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(DatasetWriter, "add_episode", _enospc)
    with pytest.raises(DiskFullError, match="disk full while writing dataset .* partial dataset was removed"):
        C.load_or_collect(_cfg(), root=tmp_path, env_factory=fake_factory(), progress=False, **KW)
    assert not list(tmp_path.glob(f"{STAGING_PREFIX}*")) and not list(tmp_path.glob("demos-*"))


def test_failed_status_is_recorded_even_when_the_disk_refuses_a_new_file(tmp_path, monkeypatch):
    from otter_exp.runtime import rundir
    from otter_exp.runtime.status import write_failed_status

    (tmp_path / "status.json").write_text(json.dumps({"state": "running"}))
    real = Path.write_text

    def full(self, *a, **k):  # new files fail (atomic_write_text's temp), in-place writes work
        if self.name.startswith("."):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, *a, **k)

    monkeypatch.setattr(rundir.Path, "write_text", full)
    write_failed_status(tmp_path, True, "cache", DiskFullError("disk full while writing X"))
    s = json.loads((tmp_path / "status.json").read_text())
    assert s["state"] == "failed" and "disk full while writing X" in s["error"]
    assert not list(tmp_path.glob(".status.json.tmp*"))


# ---------------------------------------------------------------------------------------- real tmpfs


def test_real_full_disk_while_caching_fails_with_status_failed(tiny_run, small_tmpfs, tmp_path):
    """The tiny dataset fits, its feature cache does not: a DiskFullError (not SIGBUS), status failed
    with the reason, no partial cache left."""
    from otter_exp import pipeline
    from tests.conftest import TINY
    from tests.conftest import compose_config as compose

    root, _, _ = tiny_run
    data = json.loads((root / "run" / "products.json").read_text())
    ds_dir = Path(data["collect"]["path"])
    ds_bytes = sum(f.stat().st_size for f in ds_dir.rglob("*") if f.is_file())
    assert data["cache"]["bytes"] > 2**20
    fs = small_tmpfs(f"{ds_bytes + 2**20}")  # the dataset and 1 MiB
    shutil.copytree(ds_dir, fs / ds_dir.name)
    run = tmp_path / "run"
    cfg = compose([*TINY, f"out_dir={run}", f"data_root={fs}", "stage=cache"])
    with pytest.raises(DiskFullError, match="feature cache"):
        pipeline.run(cfg)
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "failed" and "DiskFullError" in status["error"]
    features = fs / "features"
    assert not features.exists() or not [p for p in features.iterdir() if p.is_dir()]


def test_real_full_disk_while_collecting_removes_the_staging_folder(small_tmpfs):
    fs = small_tmpfs("64k")
    with pytest.raises(DiskFullError, match="disk full while writing dataset"):
        C.load_or_collect(_cfg(), root=fs, env_factory=fake_factory(), progress=False,
                          **{**KW, "image_size": 32})
    assert not list(fs.iterdir())  # no staging folder, no lock file
