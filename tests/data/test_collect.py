"""Collection: keys, reuse without recollection, rebuilds, interrupted collections, retries, the CLI.

Most tests drive the collector with a small kinematic stand-in for the world's episode loop (same
interface as envs.episode.TabletopTaskEnv) so they run in milliseconds; ``test_real_env_*`` roll
the real scripted experts through the real scene.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from otter_exp import geometry
from otter_exp.config import DataConfig, SuiteMix
from otter_exp.data import collect as C
from otter_exp.data import expert_rollout as X
from otter_exp.data.dataset import MANIFEST, DemoDataset, IncompleteDatasetError
from otter_exp.data.mixtures import UnseenLeakError

KW = dict(image_size=8, cameras=["primary", "wrist"], max_steps=12)


class FakeSuite:
    def __init__(self, name, n_tasks=3):
        self.name, self.n_tasks = name, n_tasks

    def __len__(self):
        return self.n_tasks


class FakeEnv:
    """Kinematic stand-in: the ee moves straight to each target; the 'expert' fails on seeds % 4 == 0."""

    instances: list = []

    def __init__(self, suite, *, seed, image_size, cameras, max_steps, embodiment, fail_every=4,
                 boom_at=None):
        self.suite = FakeSuite(suite)
        self.cameras = tuple(sorted(cameras))
        self.max_steps = max_steps
        self.size = image_size
        self.fail_every = fail_every
        self.boom_at = boom_at
        self.resets = 0
        self.closed = False
        FakeEnv.instances.append(self)

    def reset(self, task_index, seed):
        self.resets += 1
        if self.boom_at is not None and self.resets >= self.boom_at:
            raise RuntimeError("simulated crash mid-collection")
        self.rng = np.random.default_rng(seed)
        self.task = SimpleNamespace(name=f"task{task_index}")
        self.instruction = f"do task {task_index}, carefully"
        self.fail = seed % self.fail_every == 0
        self.t = 0
        self.ee = np.array([0, 0, 0.2, 1, 0, 0, 0, 1, 0, 1.0])
        self.length = int(self.rng.integers(3, 7))
        return self._obs()

    def _obs(self):
        pix = {c: np.full((self.size, self.size, 3), self.t, np.uint8) for c in self.cameras}
        return {"pixels": pix, "proprio": self.ee.astype(np.float32)}

    def expert_action(self):
        target = self.ee.copy()
        target[:3] += self.rng.normal(0, 0.01, 3)
        return geometry.delta_action(self.ee, target).astype(np.float32), target.astype(np.float32)

    def step(self, action):
        self.ee = geometry.absolute_target(self.ee, np.asarray(action, np.float64))
        self.t += 1
        done = self.t >= self.length
        ok = done and not self.fail
        return SimpleNamespace(obs=self._obs(), terminated=done, truncated=self.t >= self.max_steps,
                               score=float(ok), success=ok, reason="")

    def close(self):
        self.closed = True


def fake_factory(**extra):
    return lambda suite, **kw: FakeEnv(suite, **kw, **extra)


def _cfg(episodes=4, seed=0, suites=("pnp_train",), **kw):
    return DataConfig(name="t", mixture=[SuiteMix(s, episodes) for s in suites], seed=seed, **kw)


def test_key_is_stable_and_sensitive():
    k = C.dataset_key(_cfg(), **KW)
    assert k == C.dataset_key(_cfg(), **KW) and len(k) == 12
    assert C.dataset_key(_cfg(), **{**KW, "cameras": ["wrist", "primary"]}) == k  # camera order irrelevant
    others = {
        C.dataset_key(_cfg(seed=1), **KW),
        C.dataset_key(_cfg(episodes=5), **KW),
        C.dataset_key(_cfg(), **{**KW, "image_size": 16}),
        C.dataset_key(_cfg(), **{**KW, "cameras": ["primary"]}),
        C.dataset_key(_cfg(), **{**KW, "max_steps": 13}),
        C.dataset_key(_cfg(suites=("pnp_train", "poke_train")), **KW),
    }
    assert k not in others and len(others) == 6


def test_key_refuses_unseen_and_bad_input():
    with pytest.raises(UnseenLeakError):
        C.dataset_key(_cfg(suites=("pnp_unseen",)), **KW)
    with pytest.raises(KeyError, match="known: alt"):
        C.dataset_key(_cfg(embodiment="robot2"), **KW)
    with pytest.raises(ValueError, match="max_steps"):
        C.dataset_key(_cfg(), **{**KW, "max_steps": 0})


def test_collect_keeps_successes_and_counts_retries(tmp_path):
    ds = C.collect(_cfg(episodes=6), out=tmp_path / "d", env_factory=fake_factory(), progress=False, **KW)
    assert ds.n_episodes == 6 and bool(ds.episodes["success"].all())
    rep = ds.manifest["collection"]
    assert rep["attempts"] == int(ds.episodes["attempts"].sum()) == 6 + rep["retries"]
    assert rep["retries"] == sum(rep["failures"].values())
    # seeds are those of the kept attempts, failing ones (seed % 4 == 0) were dropped
    assert all(s % 4 != 0 for s in ds.episodes["seed"])
    expected_retries = 0
    for i in range(6):
        a = 0
        while X.episode_seed(0, "pnp_train", i, a) % 4 == 0:
            a += 1
        expected_retries += a
    assert rep["retries"] == expected_retries
    assert ds.episodes["task"].tolist() == [f"task{i % 3}" for i in range(6)]  # round robin over tasks
    torch.testing.assert_close(geometry.delta_action(ds.td["proprio"].double(), ds.td["target"].double()),
                               ds.td["action"].double(), atol=1e-5, rtol=0)
    assert all(e.closed for e in FakeEnv.instances)


def test_hopeless_expert_fails_with_reason_and_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError, match="expert failed 3 times"):
        C.collect(_cfg(), out=tmp_path / "d", env_factory=fake_factory(fail_every=1), progress=False,
                  max_attempts=3, **KW)
    assert list(tmp_path.iterdir()) == []


def test_reuse_does_not_recollect(tmp_path):
    calls = []

    def counting(suite, **kw):
        calls.append(suite)
        return fake_factory()(suite, **kw)

    first = C.load_or_collect(_cfg(), root=tmp_path, env_factory=counting, progress=False, **KW)
    n_calls = len(calls)
    stamp = (first.path / MANIFEST).stat().st_mtime_ns, (first.path / "td").stat().st_ino
    again = C.load_or_collect(_cfg(), root=tmp_path, env_factory=counting, progress=False, **KW)
    assert len(calls) == n_calls  # no env built, nothing collected
    assert again.path == first.path
    assert ((again.path / MANIFEST).stat().st_mtime_ns, (again.path / "td").stat().st_ino) == stamp
    assert again.manifest["content_hash"] == first.manifest["content_hash"]
    # a different config gets its own directory
    other = C.load_or_collect(_cfg(seed=1), root=tmp_path, env_factory=counting, progress=False, **KW)
    assert other.path != first.path and len(calls) > n_calls


@pytest.mark.parametrize("field,value", [("seed", 99), ("format_version", 0), ("complete", False)])
def test_stale_dataset_under_same_key_is_rebuilt(tmp_path, field, value):
    first = C.load_or_collect(_cfg(), root=tmp_path, env_factory=fake_factory(), progress=False, **KW)
    m = json.loads((first.path / MANIFEST).read_text())
    m[field] = value
    (first.path / MANIFEST).write_text(json.dumps(m))
    rebuilt = C.load_or_collect(_cfg(), root=tmp_path, env_factory=fake_factory(), progress=False, **KW)
    assert rebuilt.path == first.path
    assert rebuilt.manifest[field] != value
    assert rebuilt.manifest["seed"] == 0 and rebuilt.manifest["complete"] is True


def test_interrupted_collection_leaves_nothing_that_loads(tmp_path):
    cfg = _cfg(episodes=6)
    with pytest.raises(RuntimeError, match="simulated crash"):
        C.load_or_collect(cfg, root=tmp_path, env_factory=fake_factory(boom_at=4), progress=False, **KW)
    path = C.dataset_dir(tmp_path, cfg, C.dataset_key(cfg, **KW))
    with pytest.raises(IncompleteDatasetError):
        DemoDataset.open(path)
    assert not [p for p in tmp_path.iterdir() if p.is_dir()]  # staging removed
    # a later run collects it properly
    ds = C.load_or_collect(cfg, root=tmp_path, env_factory=fake_factory(), progress=False, **KW)
    assert ds.n_episodes == 6


def test_interrupted_rebuild_keeps_nothing_stale_loadable(tmp_path):
    """A stale dataset being rebuilt, then interrupted: the stale one still never loads as a match."""
    first = C.load_or_collect(_cfg(), root=tmp_path, env_factory=fake_factory(), progress=False, **KW)
    m = json.loads((first.path / MANIFEST).read_text())
    m["tasks_version"] = "old"
    (first.path / MANIFEST).write_text(json.dumps(m))
    with pytest.raises(RuntimeError, match="simulated crash"):
        C.load_or_collect(_cfg(), root=tmp_path, env_factory=fake_factory(boom_at=2), progress=False, **KW)
    fields = C.key_fields(_cfg(), **KW)
    with pytest.raises(Exception, match="tasks_version"):
        DemoDataset.open(first.path, expect=fields)


def test_real_env_collection(tmp_path):
    """Two short pick-and-place demos at 16 px through the real scene and scripted expert."""
    ds = C.collect(_cfg(episodes=2), out=tmp_path / "d", progress=False, image_size=16,
                   cameras=["primary", "wrist"], max_steps=120)
    assert ds.n_episodes == 2 and bool(ds.episodes["success"].all())
    assert ds.td["pixels", "wrist"].shape[1:] == (16, 16, 3)
    assert ds.td["pixels", "primary"].float().std() > 0  # rendered, not blank
    wrist = ds.td["pixels", "wrist"]
    changed = (wrist[1:] != wrist[:-1]).flatten(1).any(1).float().mean()
    assert changed > 0.5  # a fresh frame per step, not one reused render buffer
    assert ds.episodes["task"].tolist()[0].startswith("pnp-")
    torch.testing.assert_close(geometry.delta_action(ds.td["proprio"].double(), ds.td["target"].double()),
                               ds.td["action"].double(), atol=1e-4, rtol=0)
    grip = ds.td["target"][:, 9]
    assert grip.min() < 0.5 < grip.max()  # the expert opened and closed the gripper


@pytest.mark.slow
def test_real_env_collection_all_primitives(tmp_path):
    """Two demos of each primitive through the real scene and experts; a second call reuses them."""
    cfg = {"name": "four", "seed": 0, "mixture": [{"suite": s, "episodes": 2} for s in
                                                  ("pnp_train", "poke_train", "pour_train", "drawer_train")]}
    kw = dict(image_size=16, cameras=["primary", "wrist"], max_steps=150, root=tmp_path, progress=False)
    ds = C.load_or_collect(cfg, **kw)
    suites = {"pnp_train", "poke_train", "pour_train", "drawer_train"}
    assert ds.n_episodes == 8 and set(ds.episodes["suite"]) == suites
    stamp = (ds.path / MANIFEST).stat().st_mtime_ns
    assert C.load_or_collect(cfg, **kw).path == ds.path  # reused
    assert (ds.path / MANIFEST).stat().st_mtime_ns == stamp


def test_demo_time_limit_from_run_config(compose):
    tiny, pnp = compose(["data=tiny", "tasks=tiny"]), compose(["data=pnp", "tasks=pnp"])
    assert C.demo_max_steps(tiny.data, tiny.tasks) == 80  # data's own, above the expert's need
    assert C.demo_max_steps(pnp.data, pnp.tasks) == 120  # falls back to tasks.max_steps


@pytest.mark.slow
def test_real_env_collection_is_reproducible(tmp_path):
    kw = dict(progress=False, image_size=16, cameras=["primary", "wrist"], max_steps=120)
    a = C.collect(_cfg(episodes=2, seed=5), out=tmp_path / "a", **kw)
    b = C.collect(_cfg(episodes=2, seed=5), out=tmp_path / "b", **kw)
    assert a.manifest["content_hash"] == b.manifest["content_hash"]
    c = C.collect(_cfg(episodes=2, seed=6), out=tmp_path / "c", **kw)
    assert c.manifest["key_digests"]["proprio"] != a.manifest["key_digests"]["proprio"]


def test_leftovers_of_a_killed_collection_are_cleared(tmp_path):
    """A SIGKILLed writer leaves a staging dir (no manifest): never loaded, removed by the next run."""
    cfg = _cfg()
    path = C.dataset_dir(tmp_path, cfg, C.dataset_key(cfg, **KW))
    dead = tmp_path / f".staging-{path.name}-deadbeef"
    (dead / "td").mkdir(parents=True)
    (dead / "td" / "proprio.memmap").write_bytes(b"\0" * 40)
    with pytest.raises(IncompleteDatasetError):
        DemoDataset.open(dead)
    ds = C.load_or_collect(cfg, root=tmp_path, env_factory=fake_factory(), progress=False, **KW)
    assert not dead.exists() and ds.path == path


def test_damaged_dataset_under_same_key_is_rebuilt(tmp_path):
    first = C.load_or_collect(_cfg(), root=tmp_path, env_factory=fake_factory(), progress=False, **KW)
    f = first.path / "td" / "proprio.memmap"
    f.write_bytes(f.read_bytes()[:-4])
    rebuilt = C.load_or_collect(_cfg(), root=tmp_path, env_factory=fake_factory(), progress=False, **KW)
    rebuilt.verify()
    assert rebuilt.manifest["content_hash"] == first.manifest["content_hash"]  # same seeds, same demos


def test_workers_give_the_same_dataset(tmp_path):
    cfg = _cfg(episodes=5, suites=("pnp_train", "poke_train"))
    one = C.collect(cfg, out=tmp_path / "one", env_factory=fake_factory(), progress=False, **KW)
    two = C.collect(cfg, out=tmp_path / "two", env_factory=fake_factory(), progress=False, workers=2,
                    mp_start="fork", **KW)
    assert two.manifest["content_hash"] == one.manifest["content_hash"]
    assert two.manifest["collection"]["attempts"] == one.manifest["collection"]["attempts"]
    with pytest.raises(RuntimeError, match="expert failed 2 times"):
        C.collect(cfg, out=tmp_path / "bad", env_factory=fake_factory(fail_every=1), progress=False,
                  workers=2, mp_start="fork", max_attempts=2, **KW)
    assert not (tmp_path / "bad").exists() and not list(tmp_path.glob(".staging-*"))


def _dies_once(marker):
    """An env factory whose first call, in whichever worker makes it, kills that worker with SIGSEGV
    (as Mesa's renderer does now and then); every later call builds the fake env."""
    import faulthandler
    import os
    import signal

    def factory(suite, **kw):
        if not marker.exists():
            marker.touch()
            faulthandler.disable()  # pytest's handler would print the dying worker's stacks
            os.kill(os.getpid(), signal.SIGSEGV)
        return FakeEnv(suite, **kw)

    return factory


def test_a_worker_killed_by_a_signal_costs_a_new_pool_not_the_collection(tmp_path, caplog):
    """multiprocessing.Pool waited forever for a dead worker's task; the collection now rolls the
    unfinished episodes out again in a new pool and gets the same dataset."""
    cfg = _cfg(episodes=6)
    one = C.collect(cfg, out=tmp_path / "one", env_factory=fake_factory(), progress=False, **KW)
    marker = tmp_path / "died"
    two = C.collect(cfg, out=tmp_path / "two", env_factory=_dies_once(marker), progress=False, workers=2,
                    mp_start="fork", **KW)
    assert marker.exists() and "a collection worker died" in caplog.text
    assert two.manifest["content_hash"] == one.manifest["content_hash"]
    always = tmp_path / "always"

    def always_dies(suite, **kw):
        import faulthandler
        import os
        import signal

        always.touch()
        faulthandler.disable()
        os.kill(os.getpid(), signal.SIGSEGV)

    with pytest.raises(RuntimeError, match="collection workers died"):
        C.collect(cfg, out=tmp_path / "bad", env_factory=always_dies, progress=False, workers=2,
                  mp_start="fork", **KW)
    assert not (tmp_path / "bad").exists() and not list(tmp_path.glob(".staging-*"))


def test_distractors_enter_the_key_only_when_set_and_reach_the_env(tmp_path):
    k = C.dataset_key(_cfg(), **KW)
    fields = C.key_fields(_cfg(), **KW)
    assert "distractors" not in fields  # keys of datasets collected before the option stay the same
    k0 = C.dataset_key(_cfg(distractors=[0, 0]), **KW)
    assert k0 != k and k0 != C.dataset_key(_cfg(distractors=[0, 1]), **KW)
    with pytest.raises(ValueError, match="distractors"):
        C.dataset_key(_cfg(distractors=[2, 1]), **KW)
    seen = []

    def factory(suite, **kw):
        seen.append(kw.get("distractors"))
        return FakeEnv(suite, **{k_: v for k_, v in kw.items() if k_ != "distractors"})

    C.collect(_cfg(episodes=2, distractors=[0, 0]), out=tmp_path / "d", progress=False, env_factory=factory,
              workers=1, **KW)
    assert seen and all(d == (0, 0) for d in seen)


def test_real_env_scene_without_object_distractors():
    from otter_exp.envs.episode import TabletopTaskEnv

    env = TabletopTaskEnv("pnp_train", max_steps=120, render=False, distractors=(0, 0))
    env.reset(task_index=0, episode_seed=3)
    assert len(env.layout.objects) == 1  # the target alone (containers are not objects)


def test_post_success_frames_are_recorded_after_the_success_step(tmp_path):
    short = C.collect(_cfg(episodes=3, post_success_steps=0), out=tmp_path / "a",
                      env_factory=fake_factory(), progress=False, **KW)
    longer = C.collect(_cfg(episodes=3, post_success_steps=3), out=tmp_path / "b",
                       env_factory=fake_factory(), progress=False, **KW)
    a, b = short.episodes, longer.episodes
    assert (b["length"] - a["length"]).tolist() == [3, 3, 3]
    assert (a["success_step"] == a["length"] - 1).all()  # without them a demo ends where it succeeded
    assert (b["success_step"] == a["success_step"]).all()
    assert (b["length"] - 1 - b["success_step"] == 3).all()
    assert short.manifest["post_success_steps"] == 0 and longer.manifest["post_success_steps"] == 3


def test_dataset_without_post_success_frames_is_refused_naming_the_setting(tmp_path):
    from otter_exp.data.dataset import DatasetMismatchError

    C.collect(_cfg(episodes=2, post_success_steps=0), out=tmp_path / "d", env_factory=fake_factory(),
              progress=False, **KW)
    want = C.key_fields(_cfg(episodes=2, post_success_steps=10), **KW)
    with pytest.raises(DatasetMismatchError, match="data.post_success_steps"):
        DemoDataset.open(tmp_path / "d", expect=want)


def test_dart_noise_perturbs_what_runs_not_the_labels(tmp_path):
    clean = C.collect(_cfg(episodes=4, post_success_steps=0), out=tmp_path / "a",
                      env_factory=fake_factory(), progress=False, **KW)
    noisy = C.collect(_cfg(episodes=4, post_success_steps=0, dart_noise=0.05), out=tmp_path / "b",
                      env_factory=fake_factory(), progress=False, **KW)

    def reached_error(ds):  # how far the next pose is from the recorded target (the fake ee is exact)
        errs = []
        for sl in ds.episode_slices():
            p, t = ds.td["proprio"][sl], ds.td["target"][sl]
            errs.append((p[1:, :3] - t[:-1, :3]).norm(dim=-1))
        return torch.cat(errs)

    assert reached_error(clean).max() < 1e-5  # clean: every executed action is the label
    assert reached_error(noisy).mean() > 1e-3  # noisy: the executed position was moved
    # The labels stay consistent with the state they were computed from: action = delta(ee, target).
    td = noisy.td
    torch.testing.assert_close(geometry.delta_action(td["proprio"].double(), td["target"].double()),
                               td["action"].double(), atol=1e-5, rtol=0)
    assert noisy.manifest["dart_noise"] == 0.05


def test_dart_noise_scale_is_drawn_per_episode_and_checked():
    assert X.DartNoise(0.0, 3).sigma == 0.0
    sigmas = [X.DartNoise(0.02, s).sigma for s in range(50)]
    assert all(0.0 <= s <= 0.02 for s in sigmas) and len(set(sigmas)) == 50
    assert X.DartNoise(0.02, 7).sigma == X.DartNoise(0.02, 7).sigma  # reproducible per layout seed
    ee = np.array([0, 0, 0.2, 1, 0, 0, 0, 1, 0, 1.0])
    tgt = ee.copy()
    tgt[:3] += 0.01
    assert np.allclose(X.DartNoise(0.0, 1).perturb(ee, tgt), geometry.delta_action(ee, tgt), atol=1e-6)
    with pytest.raises(ValueError, match="data.dart_noise"):
        C.key_fields(_cfg(dart_noise=-0.01), **KW)
    with pytest.raises(ValueError, match="data.post_success_steps"):
        C.key_fields(_cfg(post_success_steps=-1), **KW)
    with pytest.raises(ValueError, match=">= 0"):
        X.DartNoise(-1.0, 0)


def test_dart_fade_band_is_configurable_and_checked():
    ee = np.array([0, 0, 0.03, 1, 0, 0, 0, 1, 0, 1.0])  # 3 cm: below the default band
    tgt = ee.copy()
    seed = next(s for s in range(100) if X.DartNoise(0.05, s).sigma > 0.02)
    plain = geometry.delta_action(ee, tgt)
    assert np.allclose(X.DartNoise(0.05, seed).perturb(ee, tgt), plain, atol=1e-6)  # faded out
    low = X.DartNoise(0.05, seed, fade=(0.0, 0.02))
    assert np.abs(low.perturb(ee, tgt)[:3] - plain[:3]).max() > 1e-4  # perturbed at 3 cm
    base = C.key_fields(_cfg(dart_noise=0.02), **KW)
    assert "dart_fade" not in base  # unset: the keys of existing datasets stay the same
    assert C.key_fields(_cfg(dart_noise=0.02, dart_fade=[0.05, 0.09]), **KW)["key"] == base["key"]
    moved = C.key_fields(_cfg(dart_noise=0.02, dart_fade=[0.0, 0.04]), **KW)
    assert moved["dart_fade"] == [0.0, 0.04] and moved["key"] != base["key"]
    for bad in ([0.05, 0.05], [-0.01, 0.02], [0.1], "low"):
        with pytest.raises(ValueError, match="data.dart_fade"):
            C.key_fields(_cfg(dart_noise=0.02, dart_fade=bad), **KW)


def test_real_expert_releases_and_retreats_after_success():
    from otter_exp.envs.episode import TabletopTaskEnv

    env = TabletopTaskEnv("pnp_train", seed=0, image_size=16, max_steps=200)
    try:
        att = X.rollout_expert(env, 0, X.episode_seed(0, "pnp_train", 0, 0), post_success_steps=10)
    finally:
        env.close()
    ep = att.episode
    s = ep["success_step"]
    assert att.success and len(ep["proprio"]) == s + 11
    assert (ep["target"][s:, 9] < 0.5).all()  # the release is held in every recorded frame after it
    assert ep["proprio"][-1, 2] > ep["proprio"][s, 2] + 0.03  # and the gripper moves up, away


def test_deferred_rendering_records_the_live_pixels_and_skips_failed_attempts(monkeypatch):
    """An attempt runs without rendering and a kept one is drawn afterwards from per-frame snapshots:
    the episode must equal the one rendered live, frame for frame, and a failed attempt renders nothing."""
    from otter_exp.envs.episode import TabletopTaskEnv
    from otter_exp.envs.scene import TabletopScene

    env = TabletopTaskEnv("pnp_train", seed=0, image_size=24, max_steps=120)
    renders = []
    real_render = TabletopScene.render
    monkeypatch.setattr(TabletopScene, "render",
                        lambda self, *a, **k: renders.append(1) or real_render(self, *a, **k))
    try:
        seed = X.episode_seed(0, "pnp_train", 1, 0)
        lazy = X.rollout_expert(env, 1, seed, post_success_steps=3, dart_noise=0.02)
        live = X.rollout_expert(env, 1, seed, post_success_steps=3, dart_noise=0.02, defer_render=False)
        assert env.render_images  # restored after the deferred attempt
        env.max_steps = 3  # too short to succeed: a failed attempt
        renders.clear()
        failed = X.rollout_expert(env, 1, seed, post_success_steps=3, dart_noise=0.02)
    finally:
        env.close()
    assert lazy.success and live.success
    for cam in ("primary", "wrist"):
        assert lazy.episode["pixels"][cam].shape == (len(lazy.episode["proprio"]), 24, 24, 3)
        np.testing.assert_array_equal(lazy.episode["pixels"][cam], live.episode["pixels"][cam])
    for key in ("proprio", "action", "target", "state"):
        np.testing.assert_array_equal(lazy.episode[key], live.episode[key])
    assert not failed.success and failed.reason == "time limit" and renders == []
