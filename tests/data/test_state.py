"""The privileged state in datasets and training batches (the oracle-state row's input)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from otter_exp.data.batches import BatchSource
from otter_exp.data.dataset import DatasetWriter, DemoDataset, synthetic_episode

CAMS = ["primary", "wrist"]
SIZE, S = 8, 5
META = {"mixture": [{"suite": "synthetic", "episodes": 3}], "seed": 0}


def _episodes(n=3, state=True, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        ep = synthetic_episode(rng, length=4 + i, cameras=CAMS, image_size=SIZE, instruction=f"do {i}")
        if state:
            ep["state"] = rng.normal(size=(4 + i, S)).astype(np.float32)  # (T, S)
        out.append(ep)
    return out


def _write(path, episodes) -> DemoDataset:
    with DatasetWriter(path, cameras=CAMS, image_size=SIZE, meta=META) as w:
        for ep in episodes:
            w.add_episode(ep)
        return w.finalize()


def test_state_round_trips_and_enters_the_content_hash(tmp_path):
    eps = _episodes()
    ds = _write(tmp_path / "a", eps)
    assert ds.state_dim == S and ds.manifest["state_dim"] == S
    np.testing.assert_array_equal(ds.td["state"].numpy(), np.concatenate([e["state"] for e in eps]))
    DemoDataset.open(ds.path).verify()
    other = _episodes()
    other[1]["state"] = other[1]["state"] + 1.0
    assert _write(tmp_path / "b", other).manifest["content_hash"] != ds.manifest["content_hash"]


def test_a_dataset_without_state_loads_as_before(tmp_path):
    ds = _write(tmp_path / "a", _episodes(state=False))
    assert ds.state_dim == 0 and "state" not in ds.td.keys()
    DemoDataset.open(ds.path).verify()


def test_episodes_must_agree_on_the_state(tmp_path):
    eps = _episodes()
    del eps[1]["state"]
    with pytest.raises(ValueError, match="state has width 0"):
        _write(tmp_path / "a", eps)
    assert not (tmp_path / "a").exists()
    eps = _episodes()
    eps[2]["state"] = eps[2]["state"][:-1]
    with pytest.raises(ValueError, match="state must be"):
        _write(tmp_path / "b", eps)


def _source(ds, **kw):
    text = (torch.zeros(3, 2, 4), torch.ones(3, 2, dtype=torch.bool))
    return BatchSource(ds, context=2, horizon=3, batch_size=6, cameras=CAMS, text=text,
                       text_instructions=[f"do {i}" for i in range(3)], **kw)


def test_oracle_batches_carry_the_state_and_no_images(tmp_path):
    ds = _write(tmp_path / "a", _episodes())
    batch = _source(ds, state=True).next(torch.Generator().manual_seed(0))
    assert batch["state"].shape == (6, 2, S) and batch["proprio"].shape == (6, 2, 10)
    nested = [k for k in batch.keys(True, True) if isinstance(k, tuple)]
    assert not any(k[0] in ("pixels", "patches", "cls") for k in nested)
    # the state of each context step is the dataset's state at that frame
    w = _source(ds, state=True).sampler.sample(6, torch.Generator().manual_seed(0))
    assert torch.equal(batch["state"], ds.td["state"][w.frames])
    with pytest.raises(ValueError, match="oracle_state"):
        _source(_write(tmp_path / "b", _episodes(state=False)), state=True)
