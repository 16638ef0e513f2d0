"""The attention-map figure: the mass measure and an end-to-end run on random weights."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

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
    png = out / "attention_maps_emb_small_conv.png"
    assert png.stat().st_size > 10_000 and (out / "attention_maps_emb_small_conv.pdf").exists()
    masses = pd.read_csv(out / "mass_on_object_emb_small_conv.csv")
    values = masses.iloc[:, 1:]
    assert len(masses) == len(attention_maps.SCENES) and ((values >= 0) & (values <= 1)).all().all()


class _OneHotEncoder:
    """Patches and tokens are one-hot, so the map of a query peaks on the patch its token names."""

    grid = (2, 2)

    def preprocess(self, x):
        return x

    def encode_image(self, frames):
        return {"patches": torch.eye(4).expand(len(frames), 4, 4)}  # (S, N=4, D=4)

    def encode_text(self, phrases):
        # tokens: SOT -> patch 0, "the" -> patch 1, shape word -> patch 2, EOT -> patch 3, then padding
        f_l = torch.zeros(len(phrases), 6, 4)
        for k in range(4):
            f_l[:, k, k] = 1.0
        mask = torch.tensor([[True] * 4 + [False] * 2] * len(phrases))
        return f_l, mask


def test_query_picks_the_token_eq4_uses():
    frames = np.zeros((1, 8, 8, 3), np.uint8)
    enc = _OneHotEncoder()
    shape = attention_maps.similarity_maps(enc, frames, ["the cube"], query="shape")
    eot = attention_maps.similarity_maps(enc, frames, ["the cube"], query="eot")
    words = attention_maps.similarity_maps(enc, frames, ["the cube"], query="words")
    assert np.unravel_index(shape[0].argmax(), (2, 2)) == (1, 0)  # patch 2
    assert np.unravel_index(eot[0].argmax(), (2, 2)) == (1, 1)  # patch 3
    # the mean of "the" and the shape word splits the mass between patches 1 and 2
    assert np.isclose(words[0, 0, 1], words[0, 1, 0]) and words[0, 0, 1] > 0.45
    with pytest.raises(ValueError, match="query"):
        attention_maps.similarity_maps(enc, frames, ["the cube"], query="colour")
