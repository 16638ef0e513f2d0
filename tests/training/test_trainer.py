import logging
import os
import signal
from types import SimpleNamespace

import pandas as pd
import pytest
import torch

from otter_exp.data.augment import Augment, AugmentParams
from otter_exp.data.batches import BatchSource
from otter_exp.data.cache import build_cache
from otter_exp.runtime.checkpoint import CheckpointError, latest_checkpoint, load_checkpoint
from otter_exp.runtime.preempt import Preempted
from otter_exp.training.trainer import train
from tests.training.fakes import FakeEncoder, FakePolicy, synthetic_dataset


def _cfg(**kw):
    base = dict(steps=6, lr=3e-3, warmup_steps=2, weight_decay=0.01, grad_clip=1.0, log_every=2,
                ckpt_every=3, batch_size=8)
    base.update(kw)
    return SimpleNamespace(**base)


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    return synthetic_dataset(tmp_path_factory.mktemp("ds") / "ds", episodes=3, length=9)


def _setup(ds, tmp, cached=True, hidden=16):
    torch.manual_seed(0)  # the pipeline seeds before building the policy, too
    enc = FakeEncoder(trainable=not cached)
    policy = FakePolicy(enc, ds.cameras, horizon=2, context=2, hidden=hidden)
    instr = sorted(set(ds.instructions))
    text = enc.encode_text(instr)
    cache = None
    if cached:
        cache = build_cache(enc, ds, root=tmp / "cache", encoder_name="fake", readout="value", views=2,
                            augment=AugmentParams(), progress=False, log=lambda *_: None)
    text = tuple(t.detach() for t in text)
    src = BatchSource(ds, context=2, horizon=2, batch_size=8, cameras=ds.cameras, text=text,
                      text_instructions=instr, cache=cache,
                      augment=None if cached else Augment(AugmentParams()))
    return policy, src


def _weights(policy):
    return {k: v.clone() for k, v in policy.checkpoint_state()["weights"].items()}


@pytest.mark.parametrize("cached", [True, False])
def test_resume_after_kill_matches_uninterrupted_run(ds, tmp_path, cached):
    pol, src = _setup(ds, tmp_path, cached)
    res = train(pol, src, _cfg(), tmp_path / "a", seed=0)
    ref_w, ref_csv = _weights(pol), pd.read_csv(tmp_path / "a" / "metrics.csv")
    assert res.step == 6 and list(ref_csv["step"]) == [2, 4, 6]

    def kill(step):
        if step == 5:
            raise KeyboardInterrupt  # dies after the step-4 row was logged, last checkpoint at 3

    pol, src = _setup(ds, tmp_path, cached)
    with pytest.raises(KeyboardInterrupt):
        train(pol, src, _cfg(), tmp_path / "b", seed=0, on_step=kill)
    assert latest_checkpoint(tmp_path / "b" / "checkpoints").name == "step_0000003"
    pol, src = _setup(ds, tmp_path, cached)
    res = train(pol, src, _cfg(), tmp_path / "b", seed=0)
    assert res.resumed_from == 3
    got = pd.read_csv(tmp_path / "b" / "metrics.csv")
    assert list(got["step"]) == [2, 4, 6]
    pd.testing.assert_series_equal(got["loss"], ref_csv["loss"])
    for k, v in _weights(pol).items():
        assert torch.equal(v, ref_w[k]), k
    # Another seed gives another run: the comparison above can fail.
    pol, src = _setup(ds, tmp_path, cached)
    train(pol, src, _cfg(), tmp_path / "c", seed=1)
    assert not all(torch.equal(v, ref_w[k]) for k, v in _weights(pol).items())


def test_metrics_csv_schema_and_learning(ds, tmp_path):
    pol, src = _setup(ds, tmp_path)
    train(pol, src, _cfg(steps=60, log_every=10, ckpt_every=30, warmup_steps=5), tmp_path / "r", seed=0)
    df = pd.read_csv(tmp_path / "r" / "metrics.csv")
    assert {"step", "lr", "loss", "grad_norm", "mse", "samples_per_s"} <= set(df.columns)
    assert df["loss"].iloc[-1] < df["loss"].iloc[0]
    assert df["lr"].iloc[-1] < df["lr"].max()  # cosine decay
    ckpts = sorted(p.name for p in (tmp_path / "r" / "checkpoints").glob("step_*"))
    assert ckpts == ["step_0000030", "step_0000060"]


def test_sigterm_saves_before_exiting(ds, tmp_path):
    pol, src = _setup(ds, tmp_path)

    def term(step):
        if step == 2:
            os.kill(os.getpid(), signal.SIGTERM)

    with pytest.raises(Preempted, match="step 3"):
        train(pol, src, _cfg(), tmp_path / "p", seed=0, on_step=term)
    assert latest_checkpoint(tmp_path / "p" / "checkpoints").name == "step_0000003"
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handler restored


def test_checkpoint_of_another_architecture_is_refused(ds, tmp_path):
    pol, src = _setup(ds, tmp_path)
    train(pol, src, _cfg(steps=3), tmp_path / "r", seed=0)
    other, src2 = _setup(ds, tmp_path, hidden=32)
    before = (tmp_path / "r" / "checkpoints" / "step_0000003" / "weights.safetensors").read_bytes()
    with pytest.raises(CheckpointError, match="another architecture"):
        train(other, src2, _cfg(steps=6), tmp_path / "r", seed=0)
    with pytest.raises(CheckpointError, match="another architecture"):
        load_checkpoint(tmp_path / "r" / "checkpoints" / "step_0000003", policy=other)
    assert (tmp_path / "r" / "checkpoints" / "step_0000003" / "weights.safetensors").read_bytes() == before


def test_crash_during_save_keeps_the_previous_checkpoint(ds, tmp_path, monkeypatch):
    pol, src = _setup(ds, tmp_path)
    train(pol, src, _cfg(steps=3), tmp_path / "r", seed=0)
    import otter_exp.runtime.checkpoint as ck

    real = ck.torch.save

    def boom(*a, **k):
        real(*a, **k)
        raise OSError("disk full")

    monkeypatch.setattr(ck.torch, "save", boom)
    pol, src = _setup(ds, tmp_path)
    with pytest.raises(OSError, match="disk full"):
        train(pol, src, _cfg(steps=6), tmp_path / "r", seed=0)
    monkeypatch.setattr(ck.torch, "save", real)
    latest = latest_checkpoint(tmp_path / "r" / "checkpoints")
    assert latest.name == "step_0000003"
    load_checkpoint(latest, policy=_setup(ds, tmp_path)[0])


def test_weight_decay_groups_and_schedule():
    from otter_exp.training.optim import lr_factor, make_optimizer

    pol = FakePolicy(FakeEncoder(), ["primary"], hidden=8)
    opt = make_optimizer(pol, _cfg())
    decayed = {id(p) for p in opt.param_groups[0]["params"]}
    assert id(pol.net[0].weight) in decayed and id(pol.net[0].bias) not in decayed
    assert id(pol.logit_scale) not in decayed and id(pol.net[1].weight) not in decayed
    assert opt.param_groups[1]["weight_decay"] == 0.0
    assert not any(p is pol.encoder.proj for g in opt.param_groups for p in g["params"])  # frozen
    f = [lr_factor(s, 10, 100) for s in range(100)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0) and f[10] == pytest.approx(1.0)
    assert f[55] == pytest.approx(0.5, abs=0.02) and f[-1] < 0.01


def test_bf16_training_runs(ds, tmp_path):
    pol, src = _setup(ds, tmp_path)
    res = train(pol, src, _cfg(steps=2, log_every=1), tmp_path / "r", seed=0, precision="bf16")
    assert res.step == 2 and pd.read_csv(tmp_path / "r" / "metrics.csv")["loss"].notna().all()


@pytest.mark.parametrize("damage", ["weights", "optim", "weights_unrecorded", "optim_unrecorded"])
def test_damaged_latest_checkpoint_falls_back_to_the_previous_one(ds, tmp_path, damage, caplog):
    """A truncated file of the latest checkpoint is reported by path and training resumes from the
    previous kept checkpoint, ending where an uninterrupted run ends (also for a checkpoint saved
    before digests were recorded: the file's parse error is what finds it)."""
    import json

    pol, src = _setup(ds, tmp_path)
    train(pol, src, _cfg(), tmp_path / "ref", seed=0)
    ref_w = _weights(pol)

    def kill(step):
        if step == 5:
            raise KeyboardInterrupt

    pol, src = _setup(ds, tmp_path)
    with pytest.raises(KeyboardInterrupt):  # a checkpoint every step, the newest two kept: 4 and 5
        train(pol, src, _cfg(ckpt_every=1), tmp_path / "r", seed=0, on_step=kill)
    ckpts = tmp_path / "r" / "checkpoints"
    latest = latest_checkpoint(ckpts)
    assert latest.name == "step_0000005" and (ckpts / "step_0000004").is_dir()
    f = latest / ("optim.pt" if damage.startswith("optim") else "weights.safetensors")
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    if damage.endswith("_unrecorded"):
        state = json.loads((latest / "state.json").read_text())
        del state["files"]
        (latest / "state.json").write_text(json.dumps(state))
    pol, src = _setup(ds, tmp_path)
    with caplog.at_level(logging.INFO):
        res = train(pol, src, _cfg(ckpt_every=1), tmp_path / "r", seed=0)
    out = caplog.text
    assert str(f) in out and "damaged" in out
    assert f"fell back to {ckpts / 'step_0000004'}" in out and res.resumed_from == 4 and res.step == 6
    got = pd.read_csv(tmp_path / "r" / "metrics.csv")
    assert list(got["step"]) == [2, 4, 6]
    for k, v in _weights(pol).items():
        assert torch.equal(v, ref_w[k]), k


def test_every_checkpoint_damaged_is_an_error_naming_them(ds, tmp_path):
    pol, src = _setup(ds, tmp_path)
    train(pol, src, _cfg(steps=3, ckpt_every=3), tmp_path / "r", seed=0)
    f = tmp_path / "r" / "checkpoints" / "step_0000003" / "weights.safetensors"
    b = bytearray(f.read_bytes())
    b[-3] ^= 0xFF  # a flipped bit in the data: found by the digest, not by parsing
    f.write_bytes(bytes(b))
    pol, src = _setup(ds, tmp_path)
    with pytest.raises(CheckpointError, match=r"every checkpoint.*weights\.safetensors.*remove"):
        train(pol, src, _cfg(steps=6), tmp_path / "r", seed=0)
