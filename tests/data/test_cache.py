import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from otter_exp.data import cache as cache_mod
from otter_exp.data.augment import AugmentParams
from otter_exp.data.cache import CacheError, build_cache, open_cache
from tests.training.fakes import FakeEncoder, synthetic_dataset


@pytest.fixture
def ds(tmp_path):
    return synthetic_dataset(tmp_path / "ds", episodes=3, length=60)  # 183 frames: two chunks


PAPER_AUG = AugmentParams()


def _build(enc, ds, root, views=2, augment=PAPER_AUG):
    return build_cache(enc, ds, root=root, encoder_name="fake", readout="value", views=views,
                       augment=augment, progress=False, log=lambda *_: None)


def test_cache_shapes_dtype_reuse_and_gather(ds, tmp_path):
    enc = FakeEncoder()
    c = _build(enc, ds, tmp_path / "c")
    assert c.patches["primary"].shape == (len(ds), 2, 4, 8) and c.patches["primary"].dtype == torch.float16
    assert c.cls["wrist"].shape == (len(ds), 2, 8)
    assert c.nbytes > 0 and c.text.shape[0] == 2 and c.text_mask.dtype == torch.bool
    # The two views differ (augmented), and match the encoder run on the same augmented frames.
    assert not np.array_equal(c.patches["primary"][:, 0], c.patches["primary"][:, 1])
    frames = torch.tensor([[0, 5], [7, 182]])
    views = torch.tensor([[0, 1], [1, 0]])
    g = c.gather(frames, views)
    assert g["patches", "wrist"].shape == (2, 2, 4, 8) and g["cls", "primary"].dtype == torch.float16
    assert torch.equal(g["cls", "primary"][1, 1], c.cls["primary"][182, 0])
    # A second call reuses the directory without encoding anything.
    enc.encode_image = lambda *a: (_ for _ in ()).throw(AssertionError("re-encoded"))
    c2 = _build(enc, ds, tmp_path / "c")
    assert c2.path == c.path


def test_without_augmentation_views_equal_the_plain_encoder(ds, tmp_path):
    enc = FakeEncoder()
    c = _build(enc, ds, tmp_path / "c", views=1, augment=None)
    want = enc.encode_image(enc.preprocess(ds.td["pixels", "primary"][:4].clone()))["patches"]
    assert torch.allclose(c.patches["primary"][:4, 0].float(), want, atol=2e-3)
    with pytest.raises(ValueError, match="identical views"):
        _build(enc, ds, tmp_path / "c", views=2, augment=None)


def test_key_changes_give_their_own_directory(ds, tmp_path):
    a = _build(FakeEncoder(seed=0), ds, tmp_path / "c")
    b = _build(FakeEncoder(seed=1), ds, tmp_path / "c")  # other weights
    c = _build(FakeEncoder(seed=0), ds, tmp_path / "c", augment=AugmentParams(hue=0.05))
    assert len({a.path, b.path, c.path}) == 3


def test_mismatching_cache_is_refused_not_used(ds, tmp_path):
    enc = FakeEncoder()
    c = _build(enc, ds, tmp_path / "c")
    meta = json.loads((c.path / "meta.json").read_text())
    meta["key"]["weights_id"] = "someone-else"
    (c.path / "meta.json").write_text(json.dumps(meta))
    leaf = c.path / "td" / "patches" / "primary.memmap"
    before = leaf.read_bytes()
    with pytest.raises(CacheError, match="weights_id"):
        _build(enc, ds, tmp_path / "c")
    assert leaf.read_bytes() == before
    fields = cache_mod.key_fields(enc, ds, views=2, augment=AugmentParams(), readout="attn")
    with pytest.raises(CacheError, match="readout"):
        open_cache(c.path, fields)


def test_interrupted_build_resumes_to_identical_bytes(ds, tmp_path):
    ref = _build(FakeEncoder(), ds, tmp_path / "ref")
    enc = FakeEncoder()
    real, calls = enc.encode_image, [0]

    def dying(x):
        calls[0] += 1
        if calls[0] > 5:  # chunk 0 finishes (4 calls), chunk 1 dies
            raise KeyboardInterrupt
        return real(x)

    enc.encode_image = dying
    with pytest.raises(KeyboardInterrupt):
        _build(enc, ds, tmp_path / "c")
    d = cache_mod.cache_dir(tmp_path / "c", "fake", cache_mod.key_fields(
        enc, ds, views=2, augment=AugmentParams(), readout="value"))
    assert cache_mod.encoded_frames(TensorDict.load_memmap(d / "td")) == cache_mod.CHUNK_FRAMES
    with pytest.raises(CacheError, match="not marked complete|no meta"):
        open_cache(d, {})
    enc.encode_image = real
    c = _build(enc, ds, tmp_path / "c")
    for cam in ("primary", "wrist"):
        assert torch.equal(c.patches[cam], ref.patches[cam])
        assert torch.equal(c.cls[cam], ref.cls[cam])
    for name, rec in c.meta["files"].items():
        assert rec["sha256"] == ref.meta["files"][name]["sha256"], name


def test_cache_of_the_npy_layout_is_refused_naming_the_rebuild_and_left_as_it_is(ds, tmp_path):
    """A cache written by store format 1 (.npy arrays + progress.json) under the same key directory:
    complete or partial, it is refused with the command that rebuilds it, and nothing is overwritten."""
    enc = FakeEncoder()
    fields = cache_mod.key_fields(enc, ds, views=2, augment=PAPER_AUG, readout="value")
    d = cache_mod.cache_dir(tmp_path / "c", "fake", fields)
    d.mkdir(parents=True)
    np.save(d / "patches_primary.npy", np.zeros((len(ds), 2, 4, 8), np.float16))
    (d / "progress.json").write_text(json.dumps({"key": fields, "done": 128}))
    before = {f.name: f.read_bytes() for f in d.iterdir()}
    with pytest.raises(CacheError, match=r"store format 1 .*stage=cache"):
        _build(enc, ds, tmp_path / "c")  # partial
    (d / "meta.json").write_text(json.dumps({"key": fields, "complete": True, "files": {}, "bytes": 0,
                                             "instructions": []}))
    before["meta.json"] = (d / "meta.json").read_bytes()
    with pytest.raises(CacheError, match=rf"store format 1 .*delete {d}"):
        _build(enc, ds, tmp_path / "c")  # complete
    assert {f.name: f.read_bytes() for f in d.iterdir()} == before


def test_cache_pickles_by_path(ds, tmp_path):
    import pickle

    c = _build(FakeEncoder(), ds, tmp_path / "c")
    clone = pickle.loads(pickle.dumps(c))
    assert clone.path == c.path and torch.equal(clone.cls["wrist"], c.cls["wrist"])


def test_bf16_cache_is_its_own_cache_close_to_float32(ds, tmp_path):
    """train.cache_precision=bf16 encodes under bf16 autocast: another key (the float32 key keeps its
    old fields), features within bf16 rounding of float32's, and an unknown precision refused."""
    enc = FakeEncoder()
    kw = dict(root=tmp_path / "c", encoder_name="fake", readout="value", views=1, augment=None,
              progress=False, log=lambda *_: None)
    fp32 = build_cache(enc, ds, **kw)
    bf16 = build_cache(enc, ds, precision="bf16", **kw)
    assert fp32.path != bf16.path
    assert "precision" not in fp32.meta["key"] and bf16.meta["key"]["precision"] == "bf16"
    a, b = fp32.patches["primary"].float(), bf16.patches["primary"].float()
    assert not torch.equal(a, b)  # computed in bf16, not float32
    assert (a - b).abs().max() < 2e-2
    with pytest.raises(ValueError, match="cache precision 'fp16'"):
        build_cache(enc, ds, precision="fp16", **kw)


def test_auto_precision_follows_the_hardware(monkeypatch):
    from otter_exp.runtime import device as dev

    cpu = torch.device("cpu")
    monkeypatch.setattr(dev, "_cpu_flags", lambda: frozenset({"avx2", "avx512f"}))
    assert dev.resolve_precision("auto", cpu) == "fp32" and dev.resolve_precision(None, cpu) == "fp32"
    monkeypatch.setattr(dev, "_cpu_flags", lambda: frozenset({"avx512f", "avx512_bf16"}))
    assert dev.resolve_precision("auto", cpu) == "bf16" and dev.resolve_precision("fp32", cpu) == "fp32"
    with pytest.raises(ValueError, match="train.cache_precision='half'"):
        dev.resolve_precision("half", cpu, "train.cache_precision")
