import json

import numpy as np
import pytest

from otter_exp.pretrain.corpus import generate, load_records


def test_generator_is_deterministic_across_runs_and_workers(tmp_path, train_corpus):
    again = tmp_path / "again"
    generate(again, 24, "train", seed=5, size=96, workers=2, chunk=4, progress=False)
    a, b = np.load(train_corpus / "images.npy"), np.load(again / "images.npy")
    assert np.array_equal(a, b)
    assert np.array_equal(np.load(train_corpus / "seg.npy"), np.load(again / "seg.npy"))
    assert load_records(train_corpus) == load_records(again)
    other = tmp_path / "other"
    generate(other, 24, "train", seed=6, size=96, progress=False)
    assert not np.array_equal(a, np.load(other / "images.npy"))


def test_twins_differ_in_the_changed_object_only(train_corpus):
    recs = load_records(train_corpus)
    for r in recs:
        t = recs[r["twin"]]
        assert t["twin"] == r["i"] and t["changed"] == r["changed"]
        diff = [
            k
            for k, (o, p) in enumerate(zip(r["objects"], t["objects"]))
            if (o["color"], o["shape"]) != (p["color"], p["shape"])
        ]
        assert diff == [r["changed"]]


def test_records_match_segmentation(train_corpus):
    seg = np.load(train_corpus / "seg.npy")
    for r in load_records(train_corpus):
        for k, o in enumerate(r["objects"]):
            assert (seg[r["i"]] == k).sum() == o["px"]
    meta = json.loads((train_corpus / "meta.json").read_text())
    assert meta["n"] == 24 and meta["images_per_second"] > 0


def test_bad_arguments_fail_clearly(tmp_path):
    with pytest.raises(ValueError, match="even"):
        generate(tmp_path / "x", 5, "train", progress=False)
    with pytest.raises(ValueError, match="split"):
        generate(tmp_path / "x", 4, "nope", progress=False)


def test_containers_drawer_and_gripper_are_segmented(train_corpus):
    import json

    import numpy as np

    from otter_exp.pretrain.corpus import CONTAINER_SEG, CORPUS_VERSION, GRIPPER_SEG, load_records

    seg = np.load(train_corpus / "seg.npy")
    recs = load_records(train_corpus)
    assert json.loads((train_corpus / "meta.json").read_text())["corpus_version"] == CORPUS_VERSION
    for s, r in zip(seg, recs):
        for j, c in enumerate(r["containers"]):
            assert c["px"] == int((s == CONTAINER_SEG + j).sum())
        assert r["gripper"]["px"] == int((s == GRIPPER_SEG).sum())
    assert any(c["px"] > 0 for r in recs for c in r["containers"])


def test_training_containers_take_the_worlds_hues_object_colours_included():
    """The world's bowls and plates come in object colours too; a corpus without them taught the encoder
    to select a red plate for "the red cube". The pointing set keeps its version-2 containers."""
    from otter_exp.envs import catalog
    from otter_exp.pretrain.scenes import draw_layout

    train = [draw_layout(np.random.default_rng(i), "train", i) for i in range(400)]
    counts = np.bincount([len(t["containers"]) for t in train], minlength=3)
    assert counts[1] > 50 and counts[2] > 30  # up to two containers, like the world's target + distractor
    colours = [c["color"] for t in train for c in t["containers"]]
    assert set(colours) - set(catalog.CONTAINER_COLORS)  # object colours among them
    shares = [any(c["color"] in {o["color"] for o in t["objects"]} for c in t["containers"]) for t in train]
    assert 0.2 < np.mean(shares) < 0.6  # the hard negative: a container of an object's colour in view
    for t in train:  # no two containers alike (one caption would name both)
        kinds = [(c["kind"], c["color"]) for c in t["containers"]]
        assert len(kinds) == len(set(kinds))
    point = [draw_layout(np.random.default_rng(i), "point", i) for i in range(200)]
    assert all(c["color"] in catalog.CONTAINER_COLORS for t in point for c in t["containers"])
    assert max(len(t["containers"]) for t in point) == 1
