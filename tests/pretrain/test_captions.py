import numpy as np

from otter_exp.models.embedded import WordTokenizer
from otter_exp.pretrain.captions import matches, positive_matrix, sample_caption
from otter_exp.pretrain.corpus import load_records
from otter_exp.pretrain.scenes import PRETRAIN_HELD_OUT


def test_positive_matrix_equals_pairwise_matching(train_corpus):
    recs = load_records(train_corpus)
    rng = np.random.default_rng(0)
    caps = [sample_caption(r, rng, r["changed"]) for r in recs for _ in range(3)]
    pos = positive_matrix(recs, [q for _, q in caps])
    ref = np.array([[matches(r, q) for _, q in caps] for r in recs])
    assert (pos == ref).all()
    own = [i for i in range(len(recs)) for _ in range(3)]
    # A caption is true of the image it was written for.
    assert ref[own, np.arange(len(caps))].all()


def test_captions_use_only_vocabulary_words(train_corpus):
    tok = WordTokenizer.load()
    rng = np.random.default_rng(1)
    texts = [sample_caption(r, rng)[0] for r in load_records(train_corpus) for _ in range(20)]
    assert tok.unknown_words(texts) == set()
    assert max(len(tok.words(t)) for t in texts) <= tok.context_length - 2


def test_relation_and_attribute_matching():
    scene = {
        "objects": [
            {"color": "red", "shape": "cube", "size": "small", "px": 50, "cx": 10.0, "cy": 5.0},
            {"color": "blue", "shape": "cube", "size": "large", "px": 50, "cx": 60.0, "cy": 5.0},
            {"color": "pink", "shape": "sphere", "size": "small", "px": 2, "cx": 30.0, "cy": 5.0},
        ],
        "containers": [{"kind": "bowl", "color": "gray", "visible": True}],
        "drawer": None,
    }
    red = {"kind": "object", "color": "red", "shape": "cube"}
    blue = {"kind": "object", "color": "blue", "shape": "cube"}
    assert matches(scene, {"filters": [red, blue], "relation": "left"})
    assert not matches(scene, {"filters": [red, blue], "relation": "right"})
    assert matches(scene, {"filters": [{"kind": "object", "shape": "cube"}], "relation": None})
    # Too few visible pixels: the pink sphere is not there for captions.
    assert not matches(scene, {"filters": [{"kind": "object", "color": "pink"}], "relation": None})
    assert matches(
        scene, {"filters": [{"kind": "container", "ctype": "bowl", "color": "gray"}], "relation": None}
    )
    assert not matches(scene, {"filters": [{"kind": "drawer"}], "relation": None})


def test_train_split_never_shows_held_out_combos(train_corpus):
    for r in load_records(train_corpus):
        for o in r["objects"]:
            assert (o["color"], o["shape"]) not in PRETRAIN_HELD_OUT


def test_empty_view_caption_is_not_true_of_every_image():
    empty = {
        "objects": [{"color": "red", "shape": "cube", "size": "small", "px": 0, "cx": -1, "cy": -1}],
        "containers": [],
        "drawer": None,
    }
    full = {
        "objects": [{"color": "red", "shape": "cube", "size": "small", "px": 90, "cx": 5, "cy": 5}],
        "containers": [],
        "drawer": None,
    }
    text, q = sample_caption(empty, np.random.default_rng(0))
    assert "table" in text
    assert positive_matrix([empty, full], [q]).tolist() == [[True], [False]]


def test_focus_and_level_knobs_steer_single_object_captions():
    scene = {
        "objects": [
            {"color": "red", "shape": "cube", "size": "small", "px": 50, "cx": 10.0, "cy": 5.0},
            {"color": "blue", "shape": "sphere", "size": "large", "px": 50, "cx": 60.0, "cy": 5.0},
        ],
        "containers": [],
        "drawer": None,
    }
    rng = np.random.default_rng(2)
    caps = [sample_caption(scene, rng, 1, p_single=1.0, p_focus=1.0, level_p=(0, 1, 0, 0)) for _ in range(30)]
    assert all(q["target"] == 1 and q["filters"] == [{"kind": "object", "shape": "sphere"}] for _, q in caps)
