"""analysis.pixel_shape: the supervised shape ceiling of the pixels at a render size."""

import json

import numpy as np
import pytest
import torch

from analysis.pixel_shape import SHAPES, fit_and_score, object_crops, score_size, small_cnn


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


def test_score_on_the_first_images_counts_every_test_crop_in_its_confusion(train_corpus):
    n = len((train_corpus / "scenes.jsonl").read_text().splitlines())
    out = score_size(train_corpus, crop=16, steps=2, images=n - 2, width=2, flips=True)
    assert out["images"] == n - 2 and out["width"] == 2 and out["flips"] is True
    conf = np.array(out["confusion"])
    assert conf.shape == (len(SHAPES), len(SHAPES)) and conf.sum() == out["test_crops"]
    assert abs(np.trace(conf) / conf.sum() - out["accuracy"]) < 1e-3
    with pytest.raises(ValueError, match="holds"):
        score_size(train_corpus, crop=16, steps=1, images=n + 1)


def test_the_wider_reader_names_six_classes():
    assert small_cnn(width=2)(torch.rand(3, 3, 16, 16)).shape == (3, len(SHAPES))
    count = [sum(p.numel() for p in small_cnn(width=w).parameters()) for w in (1, 2)]
    assert count[1] > count[0]
