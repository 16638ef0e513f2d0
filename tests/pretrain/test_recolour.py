"""Repainted objects: off-catalog hues, shading kept, nothing but the objects touched, batches unchanged."""

import numpy as np
import pytest

from otter_exp.envs import catalog
from otter_exp.pretrain.captions import MIN_PX
from otter_exp.pretrain.data import BatchSampler, Corpus
from otter_exp.pretrain.recolour import MIN_CATALOG_DIST, catalog_distance, off_catalog_colour, recolour


def test_repainted_hues_are_never_a_catalog_colour():
    rng = np.random.default_rng(0)
    hues = np.stack([off_catalog_colour(rng) for _ in range(300)])  # (300, 3)
    assert (catalog_distance(hues) >= MIN_CATALOG_DIST).all()
    assert hues.std(0).min() > 0.15  # spread over the colour space, not one safe corner
    named = np.array([c[:3] for c in catalog.COLORS.values()])
    assert (catalog_distance(named) < 1e-9).all()  # the distance is to the named colours themselves
    with pytest.raises(RuntimeError, match="min_dist"):
        off_catalog_colour(rng, min_dist=2.0)  # no RGB colour is 2 from every named one


def test_recolour_repaints_only_the_objects_and_keeps_their_shading(train_corpus):
    corpus = Corpus(train_corpus)
    rng = np.random.default_rng(1)
    i = next(k for k, r in enumerate(corpus.records) if r["objects"][0]["px"] >= 40)
    image, seg, objs = np.asarray(corpus.images[i]), np.asarray(corpus.seg[i]), corpus.records[i]["objects"]
    out = recolour(image, seg, objs, rng)
    objects = np.isin(seg, list(range(len(objs))))
    assert out.dtype == np.uint8 and (out[~objects] == image[~objects]).all()
    mask = seg == 0
    assert np.abs(out[mask].astype(int) - image[mask].astype(int)).mean() > 10  # repainted
    # the shading survives: brightness of the repainted pixels follows the original's across the object
    old, new = image[mask].astype(float).sum(1), out[mask].astype(float).sum(1)
    if old.std() > 5:
        assert np.corrcoef(old, new)[0, 1] > 0.5
    with pytest.raises(ValueError, match="differ in size"):
        recolour(image, seg[:10], objs, rng)


def test_sampler_adds_repainted_copies_without_changing_the_batch(train_corpus):
    corpus = Corpus(train_corpus)
    plain = BatchSampler(corpus, 24, seed=4, grid=12).sample()
    b = BatchSampler(corpus, 24, seed=4, grid=12, n_recolour=6).sample()
    assert (b["images"] == plain["images"]).all() and b["captions"] == plain["captions"]
    r = b["recolour"]
    assert r["images"].shape == (6, 96, 96, 3) and r["rows"].shape == (6,) and r["shapes"].shape == (6, 6)
    for a, j in enumerate(r["rows"].tolist()):
        seg, rec = np.asarray(corpus.seg[b["index"][j]]), corpus.records[b["index"][j]]
        if not any(o["px"] for o in rec["objects"]):
            continue
        table = ~np.isin(seg, list(range(len(rec["objects"]))))
        assert (r["images"][a].numpy()[table] == b["images"][j].numpy()[table]).all()
        marked = {s for s, on in zip(catalog.SHAPES, r["shapes"][a].tolist()) if on}
        assert marked == {o["shape"] for o in rec["objects"] if o["px"] >= MIN_PX}
    with pytest.raises(ValueError, match="n_recolour"):
        BatchSampler(corpus, 24, n_recolour=30)
