"""The recipes of docs/architecture.md ("Recipes"), each exercised by adding a toy one.

Config-level additions (an encoder option, an ablation and its table row, a data and a tasks option)
go into a folder of the test's own, found through ``hydra.searchpath``, exactly as a user adds options
without editing the package. Code-level additions (a task suite, a primitive) are made with
``monkeypatch`` in the places the recipe names, so the package is left as it was.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import torch

from otter_exp import pipeline
from otter_exp.config import validate
from tests.conftest import TINY
from tests.conftest import compose_config as compose


def option(root: Path, group: str, name: str, text: str) -> None:
    (root / group).mkdir(parents=True, exist_ok=True)
    (root / group / f"{name}.yaml").write_text(text)


def searchpath(root: Path) -> str:
    return f"hydra.searchpath=[file://{root}]"


# ------------------------------------------------------------------------------------ an encoder


TOY_CLIP = {
    "embed_dim": 32,
    "vision_cfg": {"image_size": 32, "layers": 2, "width": 64, "head_width": 32, "patch_size": 8},
    "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 64, "heads": 2, "layers": 2},
}


def test_recipe_add_an_encoder(tmp_path, logged):
    """An open_clip architecture (registered with open_clip.add_model_config) behind a new encoder
    option: it composes, builds, gives f_v / f_l of the declared width, and sizes a policy."""
    import open_clip

    from otter_exp.models.encoders import build_encoder

    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "otter-toy-vit.json").write_text(json.dumps(TOY_CLIP))
    open_clip.add_model_config(tmp_path / "models")
    option(tmp_path / "conf", "encoder", "toy_vit", """\
defaults: [{/schema/encoder@_here_: base}, _self_]
name: toy_vit
kind: open_clip
model: otter-toy-vit
pretrained: none
image_size: 32
feature_dim: 32
""")
    cfg = compose([searchpath(tmp_path / "conf"), "encoder=toy_vit", "device=cpu", "stage=summary"])
    validate(cfg)
    enc = build_encoder(cfg.encoder, cfg.ablation)
    images = torch.randint(0, 256, (2, 32, 32, 3), dtype=torch.uint8)
    with torch.no_grad():
        f_v = enc.encode_image(images)["patches"]
        f_l, mask = enc.encode_text(["put the red cube in the black bowl", "poke the blue ball"])
    assert f_v.shape == (2, 16, 32) and f_l.shape[0] == 2 and f_l.shape[-1] == 32 and mask.any()
    pipeline.run(cfg)  # stage=summary: the policy built on this encoder's geometry
    out = logged()
    assert int(re.search(r"trainable_params=(\d+)", out).group(1)) > 0


# ------------------------------------------------------------------- an ablation and its table row


TOY_ABLATION = """\
defaults: [{/schema/ablation@_here_: base}, _self_]
name: no_fe_fl
use_fe: false   # neither the proprio embedding f_e
use_fl: false   # nor the pooled text token f'_l
"""
TOY_VARIANT = """\
# @package _global_
defaults:
  - override /ablation: no_fe_fl
variant: no_fe_fl
"""


def test_recipe_add_an_ablation(tiny_run, tmp_path):
    """A new ablation option (switches of AblationConfig) and the variant that makes it a table row:
    it trains, its step token is narrower than OTTER's, and analysis labels the run by the row."""
    from analysis.runs import run_label
    from otter_exp.summary import format_summary

    def params(c):
        return int(re.search(r"trainable_params=(\d+)", format_summary(c)).group(1))

    root, base_cfg, _ = tiny_run
    conf = tmp_path / "conf"
    option(conf, "ablation", "no_fe_fl", TOY_ABLATION)
    option(conf, "variant", "no_fe_fl", TOY_VARIANT)
    run = tmp_path / "run"
    cfg = compose([searchpath(conf), *TINY, "variant=no_fe_fl", f"out_dir={run}",
                   f"data_root={root / 'data'}", "stage=train"])
    assert cfg.ablation.use_fe is False and cfg.ablation.use_fl is False and cfg.variant == "no_fe_fl"
    pipeline.run(cfg)  # the dataset and feature cache of the session's tiny run are reused
    assert (run / "metrics.csv").is_file() and json.loads((run / "products.json").read_text())["train"]
    assert params(cfg) < params(base_cfg)
    assert run_label({"variant": cfg.variant, "ablation": {"name": "no_fe_fl"}}) == "no_fe_fl"


# ------------------------------------------------------------------------------------ a task suite


@pytest.fixture
def suites(monkeypatch):
    """Add suites the way the recipe does (a name in SUITE_NAMES, a branch in _build), undone after."""
    from otter_exp.envs import tasks

    added: dict = {}
    build = tasks._build

    def _build(name, split):
        return added[name](split) if name in added else build(name, split)

    monkeypatch.setattr(tasks, "_build", _build)
    monkeypatch.setattr(tasks, "_CACHE", dict(tasks._CACHE))

    def add(name, builder):
        added[name] = builder
        monkeypatch.setattr(tasks, "SUITE_NAMES", (*tasks.SUITE_NAMES, name))

    return add


def run_expert(suite: str, episodes: int = 1) -> list:
    from otter_exp.envs.episode import TabletopTaskEnv

    env = TabletopTaskEnv(suite, max_steps=120, render=False)
    results = []
    for i in range(episodes):
        env.reset(task_index=i % len(env.suite), episode_seed=i)
        while True:
            r = env.step(env.expert_action()[0])
            if r.terminated or r.truncated:
                break
        results.append(r)
    env.close()
    return results


def test_recipe_add_a_task_suite(suites, tmp_path):
    """A suite (two pick-and-place tasks), checked like the shipped ones, used by a data option and a
    tasks option, and solved by the scripted expert."""
    from otter_exp.data import collect as C
    from otter_exp.envs import tasks

    suites("pnp_toy", lambda split: tasks.Suite(
        "pnp_toy", tasks.get_suite("pnp_train", split).tasks[:2], "train", "two pnp tasks", split))
    assert len(tasks.get_suite("pnp_toy")) == 2 and "pnp_toy" in tasks.list_suites()
    conf = tmp_path / "conf"
    option(conf, "data", "toy", """\
defaults: [{/schema/data@_here_: base}, _self_]
name: toy
mixture:
  - {suite: pnp_toy, episodes: 2}
""")
    option(conf, "tasks", "toy", """\
defaults: [{/schema/tasks@_here_: base}, _self_]
name: toy
train_suites: [pnp_toy]
""")
    cfg = compose([searchpath(conf), "data=toy", "tasks=toy"])
    validate(cfg)
    fields = C.key_fields(cfg.data, 96, list(cfg.data.cameras), 120)  # check_mixture: known, seen only
    assert fields["mixture"][0]["suite"] == "pnp_toy"
    assert all(r.success for r in run_expert("pnp_toy"))
    # Robot-unseen attributes stay out of a train suite: the same check as for the shipped suites.
    suites("pnp_toy_bad", lambda split: tasks.Suite(
        "pnp_toy_bad", tasks.get_suite("pnp_unseen", split).tasks[:1], "train", "", split))
    with pytest.raises(ValueError, match="robot-unseen"):
        tasks.get_suite("pnp_toy_bad")


# ------------------------------------------------------------------------------------- a primitive


def test_recipe_add_a_primitive(suites, monkeypatch):
    """A "lift" primitive: its name in tasks.PRIMITIVES, a scorer (Scorer._update_lift), a scripted
    plan (Expert._plan_lift), phrasings and a suite; the world's default layout (the target and its
    distractors, no container) serves it. The expert solves it and the episode ends in success."""
    from otter_exp.envs import tasks
    from otter_exp.envs.experts import Expert
    from otter_exp.envs.scoring import Scorer

    monkeypatch.setattr(tasks, "PRIMITIVES", (*tasks.PRIMITIVES, "lift"))

    def _update_lift(self, st):
        if self.held():
            st.score, st.success, st.done, st.reason = 1.0, True, True, "lifted"

    def _plan_lift(self):
        plan = self._plan_pnp()  # reuse pick and place up to the lift
        names = [p.__name__ for p in plan]
        return plan[: names.index("lift") + 1]

    monkeypatch.setattr(Scorer, "_update_lift", _update_lift, raising=False)
    monkeypatch.setattr(Expert, "_plan_lift", _plan_lift, raising=False)

    def lift_suite(split):
        seen = tuple(tasks.seen_objects(split))
        made = [tasks.Task(name=f"lift-{c}_{s}", primitive="lift",
                           phrasings=(f"lift the {c} {s}", f"pick up the {c} {s}"), target=(c, s),
                           distractors=tuple(o for o in seen if o != (c, s)))
                for c, s in seen[:2]]
        return tasks.Suite("lift_toy", tuple(made), "train", "lift the target", split)

    suites("lift_toy", lift_suite)
    results = run_expert("lift_toy", episodes=2)
    assert all(r.success and r.reason == "lifted" for r in results)
