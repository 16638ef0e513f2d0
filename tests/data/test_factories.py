"""The data factories read everything from the config: the dataset it names, its encoder's cache."""

from __future__ import annotations

import pytest
import torch

from otter_exp.data.dataset import DatasetMismatchError
from otter_exp.data.factories import dataset_fields, make_cache, make_dataset
from tests.conftest import TINY, compose_config
from tests.training.fakes import FakeEncoder, synthetic_dataset


def test_make_dataset_opens_data_path_and_checks_it_against_the_config(tmp_path):
    ds = synthetic_dataset(tmp_path / "ds")
    cfg = compose_config([*TINY, f"data_root={tmp_path / 'root'}", f"data.path={ds.path}"])
    fields = dataset_fields(cfg)
    assert fields["image_size"] == int(cfg.encoder.image_size)
    assert fields["cameras"] == sorted(cfg.data.cameras)
    with pytest.raises(DatasetMismatchError, match="mixture"):  # the synthetic dataset holds no tiny mixture
        make_dataset(cfg)
    assert not (tmp_path / "root").exists()  # nothing collected in its place


def test_make_cache_takes_views_and_augmentation_from_the_config(tmp_path):
    ds = synthetic_dataset(tmp_path / "ds")
    cfg = compose_config([*TINY, f"data_root={tmp_path / 'root'}", "train.augment=true",
                          "train.cache_views=2"])
    enc = FakeEncoder()
    enc.readout = "value"  # what the real encoders carry (part of the cache key)
    cache = make_cache(cfg, enc, ds, log=lambda *_: None)
    assert cache.views == 2 and cache.patches["primary"].shape[:2] == (len(ds), 2)
    assert cache.path.parent == tmp_path / "root" / "features"
    with pytest.raises(ValueError, match="trainable encoder has no feature cache"):
        make_cache(cfg, FakeEncoder(trainable=True), ds)
    assert cache.td["patches", "primary"].dtype == torch.float16
