"""analysis.pixel_shape: the supervised shape ceiling of the pixels at a render size."""

import json

import numpy as np
import torch

from analysis.pixel_shape import SHAPES, fit_and_score, object_crops, score_size


def test_crops_cover_every_visible_object(train_corpus):
    images = np.load(train_corpus / "images.npy", mmap_mode="r")
    records = [json.loads(line) for line in (train_corpus / "scenes.jsonl").read_text().splitlines()]
    x, y, index, kinds, areas = object_crops(images, records, crop=16)
    visible = [(i, o) for i, r in enumerate(records) for o in r["objects"] if o["px"] >= 4]
    assert x.shape == (len(visible), 3, 16, 16) and 0.0 <= x.min() and x.max() <= 1.0
    assert y.tolist() == [SHAPES.index(o["shape"]) for _, o in visible]
    assert index.tolist() == [i for i, _ in visible] and (areas >= 4).all()
    assert set(kinds) <= {"primary", "wrist", "orbit", "close"}


def test_the_cnn_reads_a_visible_class_and_not_a_random_one():
    gen = torch.Generator().manual_seed(0)
    y = torch.randint(len(SHAPES), (400,), generator=gen)
    x = 0.1 * torch.rand(400, 3, 6, 6, generator=gen)
    for c in range(len(SHAPES)):  # each class: a bright 2x2 square at its own place
        r, q = divmod(c, 3)
        x[y == c, :, 2 * r:2 * r + 2, 2 * q:2 * q + 2] = 1.0
    train = np.arange(400) < 320
    assert (fit_and_score(x, y, train, steps=80, batch=64) == y[320:].numpy()).mean() > 0.9
    shuffled = y[torch.randperm(400, generator=gen)]  # labels unrelated to the pixels: chance
    assert (fit_and_score(x, shuffled, train, steps=80, batch=64) == shuffled[320:].numpy()).mean() < 0.4


def test_score_reports_per_kind_and_area(train_corpus):
    out = score_size(train_corpus, crop=16, steps=2)
    assert out["image_size"] == 96 and out["test_crops"] > 0 and 0.0 <= out["accuracy"] <= 1.0
    assert any(k.startswith("acc_area_") for k in out) and any(k in out for k in ("acc_primary", "acc_orbit"))
