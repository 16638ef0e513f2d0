"""The localisation probe: it finds positions that the features encode, reports guess-the-mean beside
them, and names the stage to run when a run lacks what it reads."""

import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from analysis import localise
from otter_exp.data.dataset import DatasetWriter, synthetic_episode

GRID, DIM = 8, 32


class SyntheticCache:
    """Patch features where one patch per frame shows the object and one the container (the rest
    background), and text tokens that name them: what a densely aligned encoder would give."""

    def __init__(self, cells_obj, cells_cont, gen):
        n = len(cells_obj)
        obj, cont, bg = F.normalize(torch.randn(3, DIM, generator=gen), dim=-1)
        patches = bg.expand(n, GRID * GRID, DIM).clone()
        patches[torch.arange(n), cells_obj] = obj
        patches[torch.arange(n), cells_cont] = cont
        self.patches = {"primary": patches[:, None].half().numpy()}  # (N, 1, P, D)
        self.text = torch.stack([obj, cont])[None]  # (1, 2, D)
        self.text_mask = torch.ones(1, 2, dtype=torch.bool)
        self.instructions = ["move the thing to the place"]

    def gather(self, frames, views):
        p = torch.from_numpy(self.patches["primary"][frames.reshape(-1).numpy(), views.reshape(-1).numpy()])
        return {("patches", "primary"): p.reshape(*frames.shape, *p.shape[1:])}

    def text_index(self, instructions):
        return torch.zeros(len(instructions), dtype=torch.long)


def _cell(xy):  # table xy in [-0.2, 0.2]^2 -> row-major cell of the 8 x 8 grid
    ij = np.clip(((xy + 0.2) / 0.4 * GRID).astype(int), 0, GRID - 1)
    return ij[:, 0] * GRID + ij[:, 1]


def _dataset(tmp_path, episodes=60, length=4):
    rng = np.random.default_rng(0)
    with DatasetWriter(tmp_path / "ds", cameras=["primary"], image_size=8) as w:
        for _ in range(episodes):
            ep = synthetic_episode(rng, length=length, cameras=["primary"], image_size=8,
                                   instruction="move the thing to the place")
            state = np.zeros((length, 13), np.float32)
            state[:, 0:2] = rng.uniform(-0.2, 0.2, 2)  # the object stays put in these episodes
            state[:, 8:10] = rng.uniform(-0.2, 0.2, 2)
            ep["state"] = state
            ep["target"][:, 9] = 0.0  # the gripper stays open: every frame is an approach frame
            w.add_episode(ep)
        return w.finalize()


def _synthetic_run(tmp_path, compose) -> localise.RunData:
    """A run of 60 synthetic demos whose cached features show the object and container in one cell each."""
    cfg = compose(["data=tiny", "train=tiny", "eval=tiny", "tasks=tiny", "encoder.pretrained=none"])
    ds = _dataset(tmp_path)
    state = ds.td["state"].numpy()
    cache = SyntheticCache(torch.from_numpy(_cell(state[:, 0:2])), torch.from_numpy(_cell(state[:, 8:10])),
                           torch.Generator().manual_seed(0))
    return localise.RunData(cfg, ds, cache, tmp_path)


def test_probe_reads_positions_the_features_encode(tmp_path, compose):
    data = _synthetic_run(tmp_path, compose)
    otter = localise.probe_one(data, "otter", "primary", train_episodes=50, steps=300, batch_size=64)
    # Cells are 5 cm wide: a probe that reads the selected patch's position lands within a few cm,
    # while always guessing the mean is off by ~15 cm.
    for target in localise.TARGETS:
        assert otter[f"{target}_mean_guess_cm"] > 10
        assert otter[f"{target}_cm"] < 0.4 * otter[f"{target}_mean_guess_cm"], otter
        # the fit on its own training layouts is reported too, and is no worse than on new ones here
        assert otter[f"{target}_train_cm"] < 0.4 * otter[f"{target}_mean_guess_cm"], otter
    assert otter["test_frames"] == otter["object_frames"] == otter["container_frames"] == 10 * 4


def test_centre_readout_reads_the_selection_without_learning(tmp_path, compose):
    data = _synthetic_run(tmp_path, compose)
    ds, cache = data.dataset, data.cache
    # the first 30 demos' layouts "have a same-colour object": the split reports each group
    groups = torch.from_numpy((ds.td["episode"].numpy() < 30).astype(np.int64))
    r = localise.centre_one(data, "primary", train_episodes=50, groups=groups)
    assert r["fusion"] == "centre" and r["steps"] == 0
    for target in localise.TARGETS:
        # each token's attention centre sits on its cell (5 cm): the ridge maps it to within a few cm
        assert r[f"{target}_cm"] < 0.4 * r[f"{target}_mean_guess_cm"], r
    # the test layouts are demos 50-59, all of them in the "none" group
    assert r["object_frames_none"] == r["object_frames"] == 40
    assert r["object_frames_object"] == r["object_frames_container"] == 0
    assert r["object_cm_none"] == r["object_cm"]
    # with the text tokens shuffled away from what they name, the centre no longer finds the object
    cache.text = torch.stack([cache.text[0, 1], cache.text[0, 1]])[None]  # both tokens name the container
    blind = localise.centre_one(data, "primary", train_episodes=50)
    assert blind["object_cm"] > 0.8 * blind["object_mean_guess_cm"], blind
    assert "object_cm_none" not in blind


def test_token_rows_keep_what_the_option_names():
    texts = ["move the red cube to the black bowl", "pick up the blue cylinder and put it in the tan bowl"]
    mask = torch.zeros(2, 16, dtype=torch.bool)
    mask[0, :10], mask[1, :14] = True, True  # SOT, words, EOT
    assert torch.equal(localise.token_rows(texts, mask, "all"), mask)
    eot = localise.token_rows(texts, mask, "eot")
    assert eot.sum(1).tolist() == [1, 1] and eot[0, 9] and eot[1, 13]
    drop = localise.token_rows(texts, mask, "no_colour")
    # "red" is word 2 (token 3) and "blue" word 3 (token 4); the container's colour word stays
    assert (mask & ~drop).nonzero().tolist() == [[0, 3], [1, 4]]
    with pytest.raises(localise.LocaliseError, match="names no colour"):
        localise.token_rows(["move the thing to the place"], mask[:1], "no_colour")
    with pytest.raises(localise.LocaliseError, match="--tokens"):
        localise.token_rows(texts, mask, "words")


def test_readout_of_the_end_token_alone_loses_what_only_other_tokens_name(tmp_path, compose):
    data = _synthetic_run(tmp_path, compose)
    # the synthetic instruction's two tokens name the object, then the container (its last token)
    data.text_mask = localise.token_rows(data.cache.instructions, data.cache.text_mask, "eot")
    r = localise.centre_one(data, "primary", train_episodes=50)
    assert r["container_cm"] < 0.4 * r["container_mean_guess_cm"], r
    assert r["object_cm"] > 0.8 * r["object_mean_guess_cm"], r


def test_phase_masks_follow_the_grasp_and_the_success_step(tmp_path):
    rng = np.random.default_rng(1)
    with DatasetWriter(tmp_path / "ds", cameras=["primary"], image_size=8) as w:
        ep = synthetic_episode(rng, length=6, cameras=["primary"], image_size=8)
        ep["target"][:, 9] = [0, 0, 1, 1, 0, 0]  # closes at step 2
        ep["success_step"] = 3
        w.add_episode(ep)
        ds = w.finalize()
    m = localise.phase_masks(ds)
    assert m[:, 0].tolist() == [True, True, False, False, False, False]  # the object: before the grasp
    assert m[:, 1].tolist() == [True, True, True, True, False, False]  # the container: until success


def test_runs_without_cache_or_state_name_the_stage(tmp_path, compose):
    from omegaconf import OmegaConf

    cfg = compose(["data=tiny", "train=tiny", "eval=tiny", "tasks=tiny", "encoder.pretrained=none"])
    run = tmp_path / "run"
    run.mkdir()
    OmegaConf.save(cfg, run / "config.yaml")
    with pytest.raises(localise.LocaliseError, match="stage=collect"):
        localise.open_run(run)
    ds_dir = tmp_path / "nostate"
    rng = np.random.default_rng(0)
    with DatasetWriter(ds_dir, cameras=["primary"], image_size=8) as w:
        w.add_episode(synthetic_episode(rng, length=3, cameras=["primary"], image_size=8))
        w.finalize()
    (run / "products.json").write_text(json.dumps({"collect": {"path": str(ds_dir)}}))
    with pytest.raises(localise.LocaliseError, match="stage=cache"):
        localise.open_run(run)
    (run / "products.json").write_text(json.dumps({"collect": {"path": str(ds_dir)},
                                                   "cache": {"path": str(tmp_path / "nocache")}}))
    with pytest.raises(localise.LocaliseError, match="privileged state"):
        localise.open_run(run)
    with pytest.raises(localise.LocaliseError, match="not a run directory"):
        localise.open_run(tmp_path / "nowhere")


def test_cli_on_a_real_run(tiny_run, capsys):
    root, _, _ = tiny_run
    assert localise.main([str(root / "run"), "--steps", "3", "--train-episodes", "1"]) == 0
    # a setting other than the defaults gets its own file: runs at other settings do not overwrite it
    rows = json.loads((root / "run" / "localise" / "localise-steps_3-train_episodes_1.json").read_text())
    assert {(r["fusion"], r["camera"]) for r in rows} >= {("otter", "primary"), ("dfp", "primary")}
    # the patch floor: finite for the fixed primary camera, below guessing the mean; none for the wrist
    for r in rows:
        for t in localise.TARGETS:
            if r["camera"] == "primary":
                assert 0 < r[f"{t}_patch_floor_cm"] < r[f"{t}_mean_guess_cm"], r
            else:
                assert r[f"{t}_patch_floor_cm"] is None or np.isnan(r[f"{t}_patch_floor_cm"])
    # the parameter-free centre, split by layouts rebuilt from the demos' suite, task and seed
    out = root / "run" / "localise-layout"
    assert localise.main([str(root / "run"), "--fusions", "centre", "--train-episodes", "1", "--by-layout",
                          "--out", str(out)]) == 0
    rows = json.loads((out / "localise-train_episodes_1.json").read_text())
    assert {r["fusion"] for r in rows} == {"centre"}
    for r in rows:
        assert sum(r[f"object_frames_{g}"] for g in localise.LAYOUT_GROUPS) == r["object_frames"]
    with pytest.raises(SystemExit, match="fusion 'pixels'"):
        localise.main([str(root / "run"), "--fusions", "pixels"])
    assert all(r["object_cm"] >= 0 and r["object_mean_guess_cm"] >= 0 for r in rows)
    assert "guess" in capsys.readouterr().out
