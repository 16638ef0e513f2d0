"""The attention-map figure: the mass measure and an end-to-end run on random weights."""

from __future__ import annotations

import numpy as np

from analysis import attention_maps


def test_mass_on_object_counts_covered_patches():
    att = np.zeros((4, 4))
    att[1, 2] = 0.7
    att[3, 3] = 0.3
    mask = np.zeros((32, 32), bool)
    mask[8:16, 16:24] = True  # exactly patch (1, 2) at 8 px per patch
    assert attention_maps.mass_on_object(att, mask) == 0.7


def test_figure_on_random_weights(tmp_path):
    out = attention_maps.main(["--pretrained", "none", "--out", str(tmp_path)])
    png = out / "attention_maps_emb_small.png"
    assert png.stat().st_size > 10_000 and (out / "attention_maps_emb_small.pdf").exists()
