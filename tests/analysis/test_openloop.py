"""Open-loop chunk errors: exact bookkeeping with a policy that knows the labels, and the CLI on a run."""

import json

import numpy as np
import pandas as pd
import torch

from analysis import openloop
from otter_exp import geometry
from otter_exp.data.dataset import DemoDataset


class LabelPolicy:
    """Predicts the expert's own chunk (found by matching the latest proprio), plus a fixed offset."""

    context, horizon, cameras = 2, 4, ["primary"]

    def __init__(self, ds, offset):
        self.ds, self.offset = ds, offset

    def predict_action_chunk(self, obs):
        p = obs["proprio"][0, -1]
        td = self.ds.td
        t = int(torch.nonzero((td["proprio"] == p).all(-1))[0])
        ep = int(td["episode"][t])
        last = int(torch.nonzero(td["episode"] == ep).max())
        idx = np.minimum(np.arange(t, t + self.horizon), last)
        label = geometry.delta_action(p[None].expand(self.horizon, -1), td["target"][idx])
        label[:, 0] += self.offset
        return label[None]


def test_errors_are_zero_for_the_labels_and_the_offset_for_an_offset(tiny_run):
    root, _, _ = tiny_run
    ds = DemoDataset.open(json.loads((root / "run" / "products.json").read_text())["collect"]["path"])
    exact = openloop.chunk_errors(LabelPolicy(ds, 0.0), ds, [0, 1], stride=2)
    assert len(exact) == 4 and (exact["pos_err_m"] < 1e-6).all() and (exact["grip_err"] < 1e-6).all()
    assert (exact["label_m"] > 0).all()
    off = openloop.chunk_errors(LabelPolicy(ds, 0.01), ds, [0, 1], stride=2)
    np.testing.assert_allclose(off["pos_err_m"], 0.01, atol=1e-5)


def test_cli_writes_one_row_per_chunk_index(tiny_run, tmp_path):
    root, cfg, _ = tiny_run
    df = openloop.main([str(root / "run"), "--episodes", "2", "--out", str(tmp_path)])
    saved = pd.read_csv(tmp_path / "openloop.csv")
    assert len(saved) == cfg.policy.horizon == len(df)
    assert np.isfinite(saved["pos_err_m"]).all() and (saved["windows"] > 0).all()
