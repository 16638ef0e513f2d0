"""The one build path: the policy of a run is the same module with the same initial weights wherever it
is built (training, evaluation, ``load_policy``), and a summary builds no frozen encoder."""

from __future__ import annotations

import pytest
import torch

from otter_exp.data.dataset import DatasetMismatchError
from otter_exp.factories import (
    dataset_fields,
    make_batches,
    make_cache,
    make_dataset,
    make_encoder,
    make_policy,
)
from tests.conftest import TINY
from tests.training.fakes import FakeEncoder, synthetic_dataset


def test_make_policy_is_seeded_by_the_config(compose):
    cfg = compose(TINY)
    a, b = make_policy(cfg, make_encoder(cfg)), make_policy(cfg, make_encoder(cfg))
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(x, y), name
    other = make_policy(compose([*TINY, "seed=1"]), make_encoder(cfg))
    assert not torch.equal(other.head.weight, a.head.weight)


def test_a_policy_without_its_frozen_encoder_has_the_same_shape(compose):
    cfg = compose(TINY)
    full, bare = make_policy(cfg, make_encoder(cfg)), make_policy(cfg, with_encoder=False)
    assert bare.encoder is None and full.encoder is not None
    assert (bare.feature_dim, bare.grid) == (full.feature_dim, full.grid)
    parts = full.parameter_breakdown()
    assert parts.pop("encoder") == 0  # a frozen encoder trains nothing
    assert bare.parameter_breakdown() == parts
    trainable = make_policy(compose([*TINY, "ablation=no_clip_vision"]), with_encoder=False)
    assert trainable.encoder is not None and trainable.parameter_breakdown()["encoder"] > 0


def test_make_batches_splits_the_batch_over_the_processes(compose, tmp_path):
    from tests.training.fakes import synthetic_dataset

    cfg = compose([*TINY, "train.batch_size=8", "train.augment=false"])
    ds = synthetic_dataset(tmp_path / "d")
    enc = make_encoder(cfg)
    batches = make_batches(cfg, cfg.train, ds, None, enc, world_size=2)
    assert batches.batch_size == 4 and batches.cache is None and batches.augment is None


def test_make_dataset_opens_data_path_and_checks_it_against_the_config(compose, tmp_path):
    ds = synthetic_dataset(tmp_path / "ds")
    cfg = compose([*TINY, f"data_root={tmp_path / 'root'}", f"data.path={ds.path}"])
    fields = dataset_fields(cfg)
    assert fields["image_size"] == int(cfg.encoder.image_size)
    assert fields["cameras"] == sorted(cfg.data.cameras)
    with pytest.raises(DatasetMismatchError, match="mixture"):  # the synthetic dataset holds no tiny mixture
        make_dataset(cfg)
    assert not (tmp_path / "root").exists()  # nothing collected in its place


def test_make_cache_takes_views_and_augmentation_from_the_config(compose, tmp_path):
    ds = synthetic_dataset(tmp_path / "ds")
    cfg = compose([*TINY, f"data_root={tmp_path / 'root'}", "train.augment=true", "train.cache_views=2"])
    enc = FakeEncoder()
    enc.readout = "value"  # what the real encoders carry (part of the cache key)
    cache = make_cache(cfg, enc, ds, log=lambda *_: None)
    assert cache.views == 2 and cache.patches["primary"].shape[:2] == (len(ds), 2)
    assert cache.path.parent == tmp_path / "root" / "features"
    with pytest.raises(ValueError, match="trainable encoder has no feature cache"):
        make_cache(cfg, FakeEncoder(trainable=True), ds)
    assert cache.td["patches", "primary"].dtype == torch.float16
