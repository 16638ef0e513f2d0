"""Run directories: stable names, saved config, refusal of a directory holding another run."""

from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from otter_exp.runtime.rundir import RunDirError, atomic_write_text, prepare_run_dir, resolve_run_dir


def test_name_is_stable_and_ignores_stage(compose, tmp_path):
    a = compose([f"out_root={tmp_path}", "stage=train"])
    b = compose([f"out_root={tmp_path}", "stage=eval", "device=cpu", "workers=2"])
    assert resolve_run_dir(a) == resolve_run_dir(b)
    c = compose([f"out_root={tmp_path}", "seed=1"])
    d = compose([f"out_root={tmp_path}", "train.lr=1e-4"])
    assert len({resolve_run_dir(x) for x in (a, c, d)}) == 3


def test_name_says_the_policy_option_used(compose, tmp_path):
    default = resolve_run_dir(compose([f"out_root={tmp_path}"]))
    assert default.name.startswith("emb_small_conv-base_narrow-otter-")
    large = resolve_run_dir(compose([f"out_root={tmp_path}", "encoder=vitl14", "policy=large"]))
    assert large.name.startswith("vitl14-large-otter-")


def test_saves_resolved_config(compose, tmp_path):
    cfg = compose([f"out_root={tmp_path}"])
    run_dir = prepare_run_dir(cfg)
    saved = OmegaConf.load(run_dir / "config.yaml")
    assert saved.encoder.name == cfg.encoder.name
    assert prepare_run_dir(cfg) == run_dir  # reopening the same run is fine


def test_refuses_other_run(compose, tmp_path):
    out = tmp_path / "run"
    prepare_run_dir(compose([f"out_dir={out}"]))
    before = (out / "config.yaml").read_text()
    with pytest.raises(RunDirError, match="policy"):
        prepare_run_dir(compose([f"out_dir={out}", "policy=large"]))
    assert (out / "config.yaml").read_text() == before


def test_refuses_foreign_directory(compose, tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "notes.txt").write_text("mine")
    with pytest.raises(RunDirError, match="not an otter-exp run"):
        prepare_run_dir(compose([f"out_dir={tmp_path / 'x'}"]))


def test_atomic_write_leaves_no_temp(tmp_path):
    atomic_write_text(tmp_path / "a.txt", "hello")
    assert (tmp_path / "a.txt").read_text() == "hello"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_evaluation_settings_are_not_part_of_the_run(compose, tmp_path):
    """Which suites are evaluated (and how) is no part of the identity; what trains is."""
    base = compose([f"out_root={tmp_path}"])
    same = [compose([f"out_root={tmp_path}", o]) for o in
            ("tasks.unseen_suites=[]", "tasks.train_suites=[pnp_combo]", "eval=paper",
             "tasks.distractors=[1,1]")]
    assert {resolve_run_dir(c) for c in same} == {resolve_run_dir(base)}
    other = [compose([f"out_root={tmp_path}", o]) for o in
             ("data.mixture=[{suite: pnp_train, episodes: 3}]", "tasks.max_steps=50")]
    assert resolve_run_dir(base) not in {resolve_run_dir(c) for c in other}


def test_a_run_named_under_the_old_identity_is_found_and_reopened(compose, tmp_path):
    """Runs made while the evaluation's tasks keys were hashed into the name keep being found."""
    import json

    from otter_exp.runtime.rundir import VOLATILE_KEYS, run_name, stable_hash

    cfg = compose([f"out_root={tmp_path}"])
    old = {k: v for k, v in OmegaConf.to_container(cfg, resolve=True).items()
           if k not in (*VOLATILE_KEYS, "eval")}
    name = resolve_run_dir(cfg).name.rsplit("-", 1)[0] + "-" + stable_hash(old)
    legacy = tmp_path / name
    legacy.mkdir()
    (legacy / "run.json").write_text(json.dumps({"hash": stable_hash(old, 40), "identity": old}))
    assert legacy.name != run_name(cfg)  # today's name hashes less
    for c in (cfg, compose([f"out_root={tmp_path}", "tasks.unseen_suites=[]"])):
        assert resolve_run_dir(c) == legacy and prepare_run_dir(c) == legacy
    with pytest.raises(RunDirError, match="seed"):
        prepare_run_dir(compose([f"out_dir={legacy}", "seed=3"]))


def test_a_run_made_before_a_key_existed_is_the_same_run(compose, tmp_path):
    """A key added to a schema since (its default is what the old run computed with) changes nothing."""
    import json

    cfg = compose([f"out_dir={tmp_path / 'run'}"])
    run = prepare_run_dir(cfg)
    record = json.loads((run / "run.json").read_text())
    del record["identity"]["policy"]["pos_scale"]
    record["hash"] = "written-before-pos_scale"
    (run / "run.json").write_text(json.dumps(record))
    assert prepare_run_dir(cfg) == run
    with pytest.raises(RunDirError, match="policy.pos_scale"):
        prepare_run_dir(compose([f"out_dir={tmp_path / 'run'}", "policy.pos_scale=2.0"]))


def test_settings_added_later_keep_earlier_run_names_while_unset():
    """The committed results are found by their run names: adding a setting must not rename them."""
    from otter_exp.config import compose as compose_root
    from otter_exp.runtime.rundir import run_name

    # The main job's default until its feature cache went bf16 (results/main_job_400x3000) ...
    assert run_name(compose_root(["encoder=emb_small", "train.cache_precision=null"])).endswith("-5a15896777")
    assert run_name(compose_root(["encoder=emb_small"])).endswith("-9ba2e1bb87")  # ... and since (bf16 cache)
    # ... and the default since its encoder became the conv stem (2026-12-21, results/main_job_conv_shape).
    assert run_name(compose_root([])) == "emb_small_conv-base_narrow-otter-pnp-s0-13562eda42"
    dfp = compose_root(["+experiment=single_primitive", "variant=dfp", "seed=1"])
    assert run_name(dfp).endswith("-e3f9f6693d")  # a committed table row
    moved = compose_root(["data.dart_fade=[0.0,0.05]"])
    assert run_name(moved) != run_name(compose_root([]))  # set: a run of its own
