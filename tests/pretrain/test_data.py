"""Object crops in the batch sampler: the zoomed records agree with the zoomed segmentation."""

import numpy as np

from otter_exp.pretrain.data import BatchSampler, Corpus


def test_crops_zoom_both_twins_and_recompute_the_records(train_corpus):
    corpus = Corpus(train_corpus)
    s = BatchSampler(corpus, 24, seed=3, p_crop=1.0)
    rec = next(r for r in corpus.records if any(o["px"] >= 24 for o in r["objects"]))
    box = s._crop_box(rec)
    assert box is not None
    top, left, side = box
    assert 40 <= side <= 72 and 0 <= top <= 96 - side and 0 <= left <= 96 - side
    img, new = s._crop(np.asarray(corpus.images[rec["i"]]), np.asarray(corpus.seg[rec["i"]]), rec, box)
    assert img.shape == (96, 96, 3) and img.dtype == np.uint8
    assert new["containers"] == [] and new["drawer"] is None and "_keys" not in new
    assert len(new["objects"]) == len(rec["objects"])
    assert sum(o["px"] for o in new["objects"]) > 0  # the zoomed-on object stays in view
    assert rec["objects"] is not new["objects"]  # the corpus' own records are left alone


def test_sampler_with_crops_keeps_every_caption_a_positive_of_its_image(train_corpus):
    b = BatchSampler(Corpus(train_corpus), 24, seed=4, p_crop=1.0).sample()
    assert b["images"].shape == (24, 96, 96, 3)
    assert b["positive"].diagonal().all()
