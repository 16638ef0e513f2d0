"""The on-disk demo format: round trip, read-only opening, refusals, and interrupted writes."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch

from otter_exp import geometry
from otter_exp.data.dataset import (
    FORMAT_VERSION,
    MANIFEST,
    DatasetError,
    DatasetMismatchError,
    DatasetWriter,
    DemoDataset,
    IncompleteDatasetError,
    synthetic_episode,
)

CAMS = ["wrist", "primary"]  # deliberately unsorted: the dataset sorts them
SIZE = 8
META = {"mixture": [{"suite": "synthetic", "episodes": 3}], "seed": 3}


def _episodes(n=3, seed=0):
    rng = np.random.default_rng(seed)
    return [
        synthetic_episode(rng, length=4 + i, cameras=CAMS, image_size=SIZE, task=f"task{i % 2}",
                          instruction=f"pick up thing, number {i}")
        for i in range(n)
    ]


def _write(path, episodes, meta=META):
    with DatasetWriter(path, cameras=CAMS, image_size=SIZE, meta=meta) as w:
        for ep in episodes:
            w.add_episode(ep)
        return w.finalize()


def test_round_trip(tmp_path):
    eps = _episodes()
    ds = _write(tmp_path / "ds", eps)
    n = sum(len(e["proprio"]) for e in eps)
    assert len(ds) == n and ds.n_episodes == 3 and ds.cameras == ["primary", "wrist"]
    m = ds.manifest
    assert m["complete"] is True and m["format_version"] == FORMAT_VERSION and m["seed"] == 3
    assert m["image_size"] == SIZE and m["mixture"] == META["mixture"]
    assert ds.td["pixels", "primary"].shape == (n, SIZE, SIZE, 3)
    assert ds.td["pixels", "primary"].dtype == torch.uint8
    for key in ("proprio", "action", "target"):
        assert ds.td[key].shape == (n, 10) and ds.td[key].dtype == torch.float32
    for key in ("episode", "step", "task_id"):
        assert ds.td[key].dtype == torch.int64
    assert ds.instructions == [e["instruction"] for e in eps]  # commas survive the CSV
    for i, (sl, ep) in enumerate(zip(ds.episode_slices(), eps)):
        np.testing.assert_array_equal(ds.td["pixels", "wrist"][sl].numpy(), ep["pixels"]["wrist"])
        np.testing.assert_array_equal(ds.td["action"][sl].numpy(), ep["action"])
        assert (ds.td["episode"][sl] == i).all()
        assert ds.td["step"][sl].tolist() == list(range(sl.stop - sl.start))
        assert ds.tasks[int(ds.td["task_id"][sl][0])] == ep["task"]
    assert ds.episodes["length"].tolist() == [4, 5, 6] and ds.episodes["start"].tolist() == [0, 4, 9]
    # stats are over all steps
    allp = np.concatenate([e["proprio"] for e in eps]).astype(np.float64)
    np.testing.assert_allclose(ds.stats["proprio"]["mean"], allp.mean(0), atol=1e-6)
    np.testing.assert_allclose(ds.stats["proprio"]["std"], allp.std(0), atol=1e-5)
    np.testing.assert_allclose(ds.stats["action"]["max"], np.concatenate([e["action"] for e in eps]).max(0))
    ds.verify()


def test_target_labels_chunks_relative_to_current_pose(tmp_path):
    """target[t] is the absolute pose of action[t]; delta_action(proprio[t], target[t]) gives it back."""
    ds = _write(tmp_path / "ds", _episodes(1))
    p, a, tg = ds.td["proprio"].double(), ds.td["action"].double(), ds.td["target"].double()
    torch.testing.assert_close(geometry.delta_action(p, tg), a, atol=1e-5, rtol=0)
    # target derived by the writer when an episode does not bring one
    ep = _episodes(1)[0]
    ep.pop("target")
    ds2 = _write(tmp_path / "ds2", [ep])
    torch.testing.assert_close(ds2.td["target"], ds.td["target"], atol=1e-5, rtol=0)


def test_opened_read_only_and_lazily(tmp_path):
    ds = _write(tmp_path / "ds", _episodes())
    before = ds.td["proprio"][0].clone()
    ds.td["proprio"][0] = 99.0  # a private copy-on-write page, never the file
    again = DemoDataset.open(tmp_path / "ds")
    torch.testing.assert_close(again.td["proprio"][0], before)
    again.verify()
    with pytest.raises(RuntimeError):
        ds.td["new_key"] = torch.zeros(len(ds))  # locked
    # pickled by path: reopened, not copied
    clone = pickle.loads(pickle.dumps(again))
    assert clone.path == again.path and len(clone) == len(again)


def test_open_refuses_other_format_version(tmp_path):
    _write(tmp_path / "ds", _episodes())
    f = tmp_path / "ds" / MANIFEST
    m = json.loads(f.read_text())
    m["format_version"] = FORMAT_VERSION + 1
    f.write_text(json.dumps(m))
    with pytest.raises(DatasetMismatchError, match="format_version") as err:
        DemoDataset.open(tmp_path / "ds")
    assert err.value.fields == ["format_version"]


def test_open_names_every_differing_field(tmp_path):
    _write(tmp_path / "ds", _episodes())
    expect = {"mixture": [{"suite": "pnp_train", "episodes": 3}], "seed": 4, "image_size": SIZE}
    with pytest.raises(DatasetMismatchError) as err:
        DemoDataset.open(tmp_path / "ds", expect=expect)
    assert err.value.fields == ["mixture", "seed"]
    assert "pnp_train" in str(err.value) and "found 3" in str(err.value)
    DemoDataset.open(tmp_path / "ds", expect={"seed": 3, "mixture": META["mixture"]})


def test_incomplete_manifest_refused(tmp_path):
    _write(tmp_path / "ds", _episodes())
    f = tmp_path / "ds" / MANIFEST
    m = json.loads(f.read_text())
    m["complete"] = False
    f.write_text(json.dumps(m))
    with pytest.raises(IncompleteDatasetError, match="incomplete"):
        DemoDataset.open(tmp_path / "ds")
    f.unlink()
    with pytest.raises(IncompleteDatasetError, match="no manifest"):
        DemoDataset.open(tmp_path / "ds")


def test_interrupted_write_leaves_nothing(tmp_path):
    eps = _episodes()
    with pytest.raises(KeyboardInterrupt):
        with DatasetWriter(tmp_path / "ds", cameras=CAMS, image_size=SIZE, meta=META) as w:
            w.add_episode(eps[0])
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(IncompleteDatasetError):
        DemoDataset.open(tmp_path / "ds")


def test_interrupted_rewrite_keeps_old_dataset(tmp_path):
    old = _write(tmp_path / "ds", _episodes(2))
    with pytest.raises(RuntimeError, match="boom"):
        with DatasetWriter(tmp_path / "ds", cameras=CAMS, image_size=SIZE, meta=META) as w:
            w.add_episode(_episodes(1, seed=5)[0])
            raise RuntimeError("boom")
    kept = DemoDataset.open(tmp_path / "ds")
    assert kept.manifest["content_hash"] == old.manifest["content_hash"]
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]


def test_bad_episodes_rejected(tmp_path):
    with DatasetWriter(tmp_path / "ds", cameras=CAMS, image_size=SIZE, meta=META) as w:
        ep = _episodes(1)[0]
        with pytest.raises(ValueError, match="cameras"):
            w.add_episode({**ep, "pixels": {"primary": ep["pixels"]["primary"]}})
        with pytest.raises(ValueError, match="uint8"):
            w.add_episode({**ep, "pixels": {c: v.astype(np.float32) for c, v in ep["pixels"].items()}})
        with pytest.raises(ValueError, match="action must be"):
            w.add_episode({**ep, "action": ep["action"][:, :9]})
        with pytest.raises(ValueError, match="NaN"):
            w.add_episode({**ep, "proprio": np.full_like(ep["proprio"], np.nan)})
        with pytest.raises(KeyError, match="instruction"):
            w.add_episode({k: v for k, v in ep.items() if k != "instruction"})
        with pytest.raises(ValueError, match="no episodes"):
            w.finalize()
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="writer-owned"):
        DatasetWriter(tmp_path / "x", cameras=CAMS, image_size=SIZE, meta={"complete": True})


def test_tampered_data_fails_verify(tmp_path):
    ds = _write(tmp_path / "ds", _episodes())
    raw = tmp_path / "ds" / "td" / "action.memmap"
    b = bytearray(raw.read_bytes())
    b[0] ^= 0xFF
    raw.write_bytes(bytes(b))
    with pytest.raises(Exception, match="action"):
        DemoDataset.open(ds.path).verify()


@pytest.mark.parametrize("damage", ["truncate", "drop_meta", "drop_table"])
def test_damaged_dataset_raises_dataset_error(tmp_path, damage):
    ds = _write(tmp_path / "ds", _episodes())
    if damage == "truncate":
        f = ds.path / "td" / "pixels" / "wrist.memmap"
        f.write_bytes(f.read_bytes()[:-5])
        size_before = f.stat().st_size
    elif damage == "drop_meta":
        (ds.path / "td" / "meta.json").unlink()
    else:
        (ds.path / "episodes.csv").unlink()
    with pytest.raises(DatasetError, match="pixels/wrist|damaged"):
        DemoDataset.open(ds.path)
    if damage == "truncate":
        assert f.stat().st_size == size_before  # opening did not pad the file
