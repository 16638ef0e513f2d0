"""Object crops in the batch sampler: the zoomed records agree with the zoomed segmentation."""

import numpy as np
import pytest

from otter_exp.pretrain.corpus import CONTAINER_SEG
from otter_exp.pretrain.data import BatchSampler, Corpus


def test_crops_zoom_both_twins_and_recompute_the_records(train_corpus):
    corpus = Corpus(train_corpus)
    s = BatchSampler(corpus, 24, seed=3, p_crop=1.0)
    rec = next(r for r in corpus.records if any(o["px"] >= 24 for o in r["objects"]))
    box = s._crop_box(rec)
    assert box is not None
    top, left, side = box
    assert 40 <= side <= 72 and 0 <= top <= 96 - side and 0 <= left <= 96 - side
    img, new, sg = s._crop(np.asarray(corpus.images[rec["i"]]), np.asarray(corpus.seg[rec["i"]]), rec, box)
    assert img.shape == (96, 96, 3) and img.dtype == np.uint8 and sg.shape == (96, 96)
    assert len(new["containers"]) == len(rec["containers"]) and "_keys" not in new
    for j, c in enumerate(new["containers"]):  # containers are recomputed from the zoomed segmentation
        assert c["px"] == int((sg == CONTAINER_SEG + j).sum())
    assert len(new["objects"]) == len(rec["objects"])
    assert sum(o["px"] for o in new["objects"]) > 0  # the zoomed-on object stays in view
    assert rec["objects"] is not new["objects"]  # the corpus' own records are left alone


def test_sampler_with_crops_keeps_every_caption_a_positive_of_its_image(train_corpus):
    b = BatchSampler(Corpus(train_corpus), 24, seed=4, p_crop=1.0).sample()
    assert b["images"].shape == (24, 96, 96, 3)
    assert b["positive"].diagonal().all()


def test_dense_batches_carry_targets_on_the_model_grid(train_corpus):
    b = BatchSampler(Corpus(train_corpus), 24, seed=4, p_crop=0.5, grid=12).sample()
    d = b["dense"]
    assert d.texts[0] == "the table" and d.cover.shape == (24, 144, len(d.texts))
    assert len(d.instructions) == 24 and d.tok_on.shape == (len(d.tok_pos), 144)
    assert d.tok_on.any(1).all() and d.ent_on.any(1).all()


def test_dense_batches_refuse_an_objects_only_corpus(train_corpus):
    corpus = Corpus(train_corpus)
    corpus.version = 1
    with pytest.raises(ValueError, match="render it again"):
        BatchSampler(corpus, 24, grid=12)
