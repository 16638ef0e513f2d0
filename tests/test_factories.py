"""The one build path: the policy of a run is the same module with the same initial weights wherever it
is built (training, evaluation, ``load_policy``), and a summary builds no frozen encoder."""

from __future__ import annotations

import torch

from otter_exp.factories import make_batches, make_encoder, make_policy
from tests.conftest import TINY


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
