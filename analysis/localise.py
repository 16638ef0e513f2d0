"""Can the policy's perception path read back where things are? The first thing to run when a policy fails.

Trains fresh copies of the run's own perception modules (Eq. 4 or the ablation's fusion, then the
camera pooler, built by the same ``OtterPolicy`` code) plus a linear head on the run's cached frame
features, to regress the target object's and the target container's table xy. Trained on the frames of
the first ``--train-episodes`` demos, tested on the frames of the remaining demos (new layouts), and
reported in cm next to guess-the-mean (the train mean). If the probe cannot beat guess-the-mean, no
policy trained on these features can place the object: the failure is perception, not control.
The same probe's error on its own training frames (``*_train_cm``) is reported beside it: a readout
that fits the training layouts but not new ones is bound by how many layouts the demos show, one that
fits neither by what the features hold. ``*_patch_floor_cm`` (primary camera) is the error of naming
exactly the patch that holds the target's centre (``otter_exp.projection.patch_floor``): a readout at
it reads position to one patch, and only sub-patch evidence gets below it.

Labels come from the dataset's privileged state (``envs.state``): the primary camera regresses table xy;
the wrist camera, which moves with the gripper, regresses xy relative to the gripper.

Beside the learned probes, ``centre`` is a readout with nothing learned in the perception path: each
text token's Eq. 4 attention centre (the softmax-weighted mean of the patch positions, at the policy's
initial 1/tau), mapped to table xy by a cubic ridge fit on the same training layouts. If the learned
probe does no better than it, the pooled token already holds all the position Eq. 4's selection
knows, and a better readout cannot help: the selection (the encoder) is the limit. ``--by-layout``
splits every error by what else on the table has the target's colour (rebuilt from each demo's suite,
task and seed, as ``analysis.layouts`` does): nothing (``none``), another object (``object``: only shape
tells them apart) or a bowl or plate (``container``).

    python -m analysis.localise runs/<run> [--fusions otter,dfp,centre] [--cameras primary,wrist]
                                [--steps 800] [--by-layout] [--tokens all|eot|no_colour]
                                [--set policy.pos_scale=0.25 ...]

writes <run>/localise/localise.csv and .json (a setting other than the defaults adds its name to the stem:
localise-policy.pos_scale_0.25, localise-steps_3000, ...) and prints the table.
"""

from __future__ import annotations

import argparse
import json
import re
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import torch
from omegaconf import OmegaConf
from torch import nn

TARGETS = ("object", "container")  # the two xy pairs the head regresses, in this order
STATE_XY = {"object": slice(0, 2), "container": slice(8, 10)}  # columns of envs.state's vector
FUSIONS = ("otter", "dfp", "xattn", "centre")  # trained probes, then the parameter-free attention centre
LAYOUT_GROUPS = ("none", "object", "container")  # --by-layout: what else has the target's colour


class LocaliseError(RuntimeError):
    """A run the probe cannot read: it names the stage or setting that provides what is missing."""


TRAIN_EPISODES = 180  # demos whose layouts the probe fits; the rest are the new layouts it is tested on
STEPS = 800  # probe training steps

TOKENS = ("all", "eot", "no_colour")  # --tokens: which of Eq. 4's text-token rows the probe's pooler reads


@dataclass
class RunData:
    cfg: object
    dataset: object
    cache: object
    run_dir: Path
    text_mask: torch.Tensor | None = None  # (U, K) the rows read (--tokens); None: the cache's own

    def rows_read(self, ti: torch.Tensor) -> torch.Tensor:
        """(M,) instruction indices -> (M, K) bool: the text tokens whose Eq. 4 rows the pooler reads."""
        return (self.cache.text_mask if self.text_mask is None else self.text_mask)[ti]


def token_rows(instructions: list[str], mask: torch.Tensor, which: str) -> torch.Tensor:
    """(U, K) bool: the tokens of each instruction whose Eq. 4 rows a readout keeps. ``all``: every real
    token; ``eot``: the end token only; ``no_colour``: all but the target's colour word (the first colour
    word: the instruction names its object first), whose row averages every object of that colour.
    Token k is the instruction's (k-1)-th word (SOT first), as the embedded tokenizer numbers them."""
    from otter_exp.envs.catalog import COLORS

    if which not in TOKENS:
        raise LocaliseError(f"--tokens {which!r}: use one of {', '.join(TOKENS)}")
    out = mask.clone() if which != "eot" else torch.zeros_like(mask)
    for i, text in enumerate(instructions):
        n = int(mask[i].sum())  # SOT, words, EOT
        if which == "eot":
            out[i, n - 1] = True
            continue
        if which == "no_colour":
            words = re.findall(r"[a-z]+", text.lower())
            colour = next((j for j, w in enumerate(words) if w in COLORS), None)
            if colour is None or colour + 1 >= n - 1:
                raise LocaliseError(f"--tokens no_colour: {text!r} names no colour among its tokens")
            out[i, colour + 1] = False
    return out


def open_run(run_dir: str | Path) -> RunData:
    """The run's config, dataset (with privileged state) and feature cache, or a LocaliseError naming
    the stage to run."""
    from otter_exp.config import load_run_config
    from otter_exp.data.cache import META, CacheError, open_cache
    from otter_exp.data.dataset import STATE_KEY, DatasetError, DemoDataset
    from otter_exp.runtime.appfiles import AppFileError, read_json

    run_dir = Path(run_dir)
    try:
        cfg = load_run_config(run_dir)
        products = read_json(run_dir / "products.json", "rerun the run's command to rewrite it", default={})
    except FileNotFoundError:
        raise LocaliseError(f"{run_dir} is not a run directory (no config.yaml)") from None
    except (ValueError, AppFileError) as e:
        raise LocaliseError(str(e)) from None
    if "collect" not in products:
        raise LocaliseError(f"{run_dir} has no dataset yet: run `python -m otter_exp stage=collect` with the "
                            "run's overrides first")
    if "cache" not in products:
        raise LocaliseError(f"{run_dir} has no feature cache (ablation {cfg.ablation.name!r} may train "
                            "from pixels or skip it): run `python -m otter_exp stage=cache` with the run's "
                            "overrides first; the probe reads cached frame features")
    try:
        ds = DemoDataset.open(products["collect"]["path"])
    except DatasetError as e:
        raise LocaliseError(f"the run's dataset cannot be opened: {e}") from e
    if STATE_KEY not in ds.td.keys():
        raise LocaliseError(f"dataset {ds.path} carries no privileged state (collected before it was "
                            "recorded): delete the folder and recollect it with `python -m otter_exp "
                            "stage=collect`")
    path = Path(products["cache"]["path"])
    try:
        key = json.loads((path / META).read_text())["key"]
        cache = open_cache(path, key)
    except (OSError, KeyError, json.JSONDecodeError, CacheError) as e:
        raise LocaliseError(f"feature cache {path} cannot be opened ({e}): run `python -m otter_exp "
                            "stage=cache` with the run's overrides") from e
    return RunData(cfg, ds, cache, run_dir)


def labels(ds, camera: str) -> torch.Tensor:
    """(N, 4) float32: object xy, container xy per frame; relative to the gripper for the wrist camera."""
    state = ds.td["state"].float()  # (N, S)
    out = torch.cat([state[:, STATE_XY[t]] for t in TARGETS], dim=1)  # (N, 4)
    if camera == "wrist":
        out = out - ds.td["proprio"][:, :2].float().repeat(1, 2)
    return out


def phase_masks(ds) -> torch.Tensor:
    """(N, 2) bool: frames where each target still has to be found. The object until the expert first
    closes the gripper (the approach; afterwards it rides in the hand), the container until the step
    that completed the task (or the episode's end). Both the loss and the reported errors use them:
    averaged over every frame, the wrist camera's relative offsets would be dominated by the frames
    where the gripper already sits on the object."""
    grip = ds.td["target"][:, 9] > 0.5  # (N,) the expert's commanded closure
    step = ds.td["step"]  # (N,)
    obj, cont = torch.zeros_like(grip), torch.zeros_like(grip)
    for (_, row) in ds.episodes.iterrows():
        s, n = int(row["start"]), int(row["length"])
        closed = torch.nonzero(grip[s : s + n])
        first = int(closed[0]) if len(closed) else n
        obj[s : s + first] = True
        done = int(row.get("success_step", -1))
        cont[s : s + n] = step[s : s + n] <= (done if done >= 0 else n)
    return torch.stack([obj, cont], dim=1)


def split_frames(ds, train_episodes: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Dataset rows of the first ``train_episodes`` episodes and of the rest (new layouts)."""
    eps = ds.episodes
    if not 0 < train_episodes < len(eps):
        raise LocaliseError(f"--train-episodes={train_episodes} must lie in [1, {len(eps) - 1}] "
                            f"(the dataset has {len(eps)} episodes)")
    rows = [torch.arange(int(s), int(s) + int(n)) for s, n in zip(eps["start"], eps["length"])]
    return torch.cat(rows[:train_episodes]), torch.cat(rows[train_episodes:])


class Probe(nn.Module):
    """A fresh perception path of the run's policy for one camera (fusion as given) + a linear head."""

    def __init__(self, cfg, fusion: str, camera: str, dim: int, grid: tuple[int, int]):
        super().__init__()
        from otter_exp.models.policy import OtterPolicy

        ablation = OmegaConf.merge(cfg.ablation, {"fusion": fusion, "use_fl": False, "step_input": "vision",
                                                  "vision": "clip", "finetune_encoder": False})
        # Only the camera's extraction and pooler are used; the transformer is built and left alone.
        self.policy = OtterPolicy(cfg.policy, ablation, dim, [camera], grid=grid)
        self.camera = camera
        width = self.policy.vision_pool[camera].out_dim
        self.head = nn.Linear(width, 2 * len(TARGETS))

    def forward(self, feat: torch.Tensor, f_l: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """feat (M, N, D), f_l (M, K, D), mask (M, K) -> (M, 4) normalised xy predictions."""
        return self.head(self.policy.camera_token(self.camera, feat, f_l, mask))


def _features(cache, rows: torch.Tensor, camera: str) -> torch.Tensor:
    views = torch.zeros(len(rows), 1, dtype=torch.long)  # view 0: the un-augmented frame
    return cache.gather(rows[:, None], views)["patches", camera][:, 0].float()  # (M, N, D)


def probe_one(data: RunData, fusion: str, camera: str, *, train_episodes: int = TRAIN_EPISODES,
              steps: int = STEPS, batch_size: int = 128, lr: float = 1e-3, seed: int = 0,
              groups: torch.Tensor | None = None) -> dict:
    """Train one probe and return its test errors (cm) next to guess-the-mean (per ``groups`` (N,) long
    of LAYOUT_GROUPS when given)."""
    ds, cache = data.dataset, data.cache
    if camera not in cache.patches:
        raise LocaliseError(f"camera {camera!r} is not in the cache (it has {sorted(cache.patches)})")
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    train_rows, test_rows = split_frames(ds, train_episodes)
    y, keep, mean, frame_text = _targets(ds, cache, camera, train_rows)
    m = keep.float()  # (N, 4) which labels count
    mt = m[train_rows]
    std = (((y[train_rows] - mean) ** 2 * mt).sum(0) / mt.sum(0).clamp_min(1)).sqrt().clamp_min(1e-4)
    sample = _features(cache, train_rows[:1], camera)
    probe = Probe(data.cfg, fusion, camera, sample.shape[-1], _grid(sample.shape[1]))
    params = [q for q in probe.parameters() if q.requires_grad]
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=0.01)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.1)
    t0 = time.perf_counter()
    probe.train()
    for _ in range(steps):
        rows = train_rows[torch.randint(len(train_rows), (batch_size,), generator=gen)]  # (M,)
        ti = frame_text[rows]
        pred = probe(_features(cache, rows, camera), cache.text[ti], data.rows_read(ti))  # (M, 4)
        err = nn.functional.smooth_l1_loss(pred, (y[rows] - mean) / std, beta=0.1, reduction="none")
        loss = (err * m[rows]).sum() / m[rows].sum().clamp_min(1)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
    probe.eval()
    seconds = round(time.perf_counter() - t0, 1)

    def predict(rows: torch.Tensor) -> torch.Tensor:
        preds = []
        with torch.no_grad():
            for chunk in rows.split(512):
                ti = frame_text[chunk]
                preds.append(probe(_features(cache, chunk, camera), cache.text[ti], data.rows_read(ti)))
        return torch.cat(preds) * std + mean  # (M, 4) metres

    out = {"fusion": fusion, "camera": camera, "train_frames": len(train_rows), "test_frames": len(test_rows),
           "steps": steps, "seconds": seconds}
    return out | _report(predict, y, keep, mean, train_rows, test_rows, groups)


def _errors(pred: torch.Tensor, truth: torch.Tensor, keep: torch.Tensor, mean: torch.Tensor) -> dict:
    """Per target: (frames, mean error cm, median cm, guess-the-mean cm) over the frames where it is to
    be found. pred / truth (M, 4) metres, keep (M, 4) bool, mean (4,) the training mean."""
    res = {}
    for i, name in enumerate(TARGETS):
        xy = slice(2 * i, 2 * i + 2)
        k = keep[:, 2 * i]  # (M,) frames where this target is still to be found
        err = (pred[k, xy] - truth[k, xy]).norm(dim=-1) * 100  # (M',) cm
        base = (mean[xy][None] - truth[k, xy]).norm(dim=-1) * 100
        nan = float("nan")
        res[name] = (int(k.sum()), float(err.mean()) if len(err) else nan,
                     float(err.median()) if len(err) else nan, float(base.mean()) if len(err) else nan)
    return res


def _report(predict, y, keep, mean, train_rows, test_rows, groups=None) -> dict:
    """The columns of one readout: errors on new layouts, guess-the-mean, the fit on (every 8th of) its
    own training frames and, given ``groups`` (N,) long (LAYOUT_GROUPS), the new-layout error per group."""
    out = {}
    # A readout that fits the training layouts but not new ones is limited by the number of layouts;
    # one that fits neither, by the features.
    fit = _errors(predict(train_rows[::8]), y[train_rows[::8]], keep[train_rows[::8]], mean)
    pred = predict(test_rows)  # (M, 4)
    for name, (n, err, med, guess) in _errors(pred, y[test_rows], keep[test_rows], mean).items():
        out[f"{name}_frames"] = n
        out[f"{name}_cm"] = round(err, 2)
        out[f"{name}_median_cm"] = round(med, 2)
        out[f"{name}_mean_guess_cm"] = round(guess, 2)
        out[f"{name}_train_cm"] = round(fit[name][1], 2)
        out[f"{name}_train_median_cm"] = round(fit[name][2], 2)
    if groups is not None:
        for value, tag in enumerate(LAYOUT_GROUPS):
            k = groups[test_rows] == value  # (M,)
            part = _errors(pred[k], y[test_rows][k], keep[test_rows][k], mean)
            for name, (n, err, med, _) in part.items():
                out[f"{name}_frames_{tag}"] = n
                out[f"{name}_cm_{tag}"] = round(err, 2)
                out[f"{name}_median_cm_{tag}"] = round(med, 2)
    return out


STATE_XYZ = {"object": slice(0, 3), "container": slice(8, 11)}  # world xyz of each target (envs.state)


def patch_floor(data: RunData, camera: str, rows: torch.Tensor, keep: torch.Tensor) -> dict:
    """Per target, the mean table-xy error (cm) over ``rows`` (where ``keep`` (N, 4) says the target is
    to be found) of a readout that knows which patch holds the target's centre and answers with that
    patch's centre (``projection.patch_floor``): the resolution limit of a one-patch readout. Only for
    the fixed primary camera of one embodiment; NaN otherwise (the wrist camera moves, "mixed" data
    mixes two placements)."""
    from otter_exp.envs.scene_model import PRIMARY_PLACEMENTS
    from otter_exp.projection import patch_floor as floor

    placement = PRIMARY_PLACEMENTS.get(str(data.cfg.data.embodiment))
    nan = {f"{t}_patch_floor_cm": float("nan") for t in TARGETS}
    if camera != "primary" or placement is None:
        return nan
    size = int(data.cfg.encoder.image_size)
    side = _grid(data.cache.patches[camera].shape[-2])[0]
    state = data.dataset.td["state"][rows].double().numpy()  # (M, S)
    out = {}
    for i, t in enumerate(TARGETS):
        k = keep[rows, 2 * i].numpy()
        err = floor(placement, state[k][:, STATE_XYZ[t]], size, size / side) * 100
        out[f"{t}_patch_floor_cm"] = round(float(err.mean()), 2) if len(err) else float("nan")
    return out


def _targets(ds, cache, camera: str, train_rows: torch.Tensor):
    """What every readout of one camera needs: labels y (N, 4), keep (N, 4) bool (the frames where each
    target is to be found), the training mean (4,) and each frame's instruction index (N,)."""
    y = labels(ds, camera)  # (N, 4)
    keep = phase_masks(ds).repeat_interleave(2, dim=1)  # (N, 4)
    mt = keep[train_rows].float()
    mean = (y[train_rows] * mt).sum(0) / mt.sum(0).clamp_min(1)  # (4,)
    frame_text = cache.text_index(ds.episodes["instruction"].astype(str).tolist())[ds.td["episode"]]  # (N,)
    return y, keep, mean, frame_text


def centre_one(data: RunData, camera: str, *, train_episodes: int = TRAIN_EPISODES, ridge: float = 1e-2,
               groups: torch.Tensor | None = None, **_) -> dict:
    """The ``centre`` readout: each text token's Eq. 4 attention centre at the policy's initial 1/tau
    (nothing learned in the perception path), cubic features per token, one ridge fit to the targets."""
    ds, cache = data.dataset, data.cache
    if camera not in cache.patches:
        raise LocaliseError(f"camera {camera!r} is not in the cache (it has {sorted(cache.patches)})")
    t0 = time.perf_counter()
    train_rows, test_rows = split_frames(ds, train_episodes)
    y, keep, mean, frame_text = _targets(ds, cache, camera, train_rows)
    scale = 1.0 / float(data.cfg.policy.tau_init)
    grid = _grid(_features(cache, train_rows[:1], camera).shape[1])
    ij = torch.stack(torch.meshgrid(torch.arange(grid[0]), torch.arange(grid[1]), indexing="ij"), -1)
    cells = ij.reshape(-1, 2).float() / max(grid) - 0.5  # (N, 2) patch positions in [-0.5, 0.5)

    def features(rows: torch.Tensor) -> torch.Tensor:
        out = []
        for chunk in rows.split(1024):
            fv = _features(cache, chunk, camera)  # (M, N, D)
            ti = frame_text[chunk]
            fl, mask = cache.text[ti].float(), data.rows_read(ti)  # (M, K, D), (M, K)
            attn = (scale * torch.einsum("mkd,mnd->mkn", fl, fv)).softmax(-1)  # (M, K, N)
            c = attn @ cells  # (M, K, 2)
            a, b = c[..., 0], c[..., 1]
            poly = torch.stack([a, b, a * a, b * b, a * b, a**3, b**3, a * a * b, a * b * b], -1)  # (M, K, 9)
            poly = poly * mask[..., None]  # padded tokens read as zero
            out.append(torch.cat([poly.flatten(1), torch.ones(len(chunk), 1)], 1))  # (M, 9K + 1)
        return torch.cat(out).double()

    x = features(train_rows)
    w = torch.linalg.solve(x.T @ x + ridge * torch.eye(x.shape[1], dtype=x.dtype),
                           x.T @ (y[train_rows] - mean).double())  # (9K + 1, 4)

    def predict(rows: torch.Tensor) -> torch.Tensor:
        return (features(rows) @ w).float() + mean  # (M, 4) metres

    out = {"fusion": "centre", "camera": camera, "train_frames": len(train_rows),
           "test_frames": len(test_rows), "steps": 0}
    out |= _report(predict, y, keep, mean, train_rows, test_rows, groups)
    out["seconds"] = round(time.perf_counter() - t0, 1)
    return out


def layout_groups(data: RunData) -> torch.Tensor:
    """(N,) long index into LAYOUT_GROUPS per frame: what else in its demo's layout has the target's
    colour (a container counts first), rebuilt from each demo's suite, task and seed (an env reset per
    demo, no policy; ``analysis.layouts``)."""
    from analysis.layouts import LayoutsError, episode_facts

    eps = data.dataset.episodes
    missing = [c for c in ("suite", "task_id", "seed", "instruction") if c not in eps.columns]
    if missing:
        raise LocaliseError(f"the dataset's episodes.csv lacks {missing}: recollect it (stage=collect) to "
                            "split by layout")
    try:
        facts = episode_facts(eps, data.cfg, task="task_id")
    except LayoutsError as e:
        raise LocaliseError(f"the demos' layouts cannot be rebuilt: {e}") from None
    codes = [2 if f["same_colour_container"] else 1 if f["same_colour"] else 0 for f in facts]
    return torch.tensor(codes, dtype=torch.long)[data.dataset.td["episode"]]  # (N,)


def _grid(n: int) -> tuple[int, int]:
    side = int(round(n**0.5))
    if side * side != n:
        raise LocaliseError(f"{n} patches do not form a square grid")
    return side, side


def localise(run_dir: str | Path, fusions=("otter", "dfp"), cameras=None, overrides=(), by_layout=False,
             tokens: str = "all", **kw) -> pd.DataFrame:
    """One readout per (fusion, camera): a trained probe for otter, dfp and xattn, the parameter-free
    attention centre for ``centre``. ``overrides`` (``policy.pos_scale=0.25`` ...) change the fresh
    perception modules the probe builds (not the run), to measure a setting before training with it;
    ``by_layout`` adds each error per LAYOUT_GROUPS; ``tokens`` (TOKENS) keeps only some text tokens'
    Eq. 4 rows, to see which tokens carry the position (dfp reads no text and ignores it)."""
    data = open_run(run_dir)
    if tokens != "all":
        data.text_mask = token_rows(list(data.cache.instructions), data.cache.text_mask, tokens)
    if overrides:
        try:
            data.cfg = OmegaConf.merge(data.cfg, OmegaConf.from_dotlist(list(overrides)))
        except Exception as e:  # a malformed or unknown key: name it, with the fix
            raise LocaliseError(f"--set {' '.join(overrides)}: {e}") from None
    cameras = list(cameras or sorted(data.cache.patches))
    for f in fusions:
        if f not in FUSIONS:
            raise LocaliseError(f"fusion {f!r}: the probe supports {', '.join(FUSIONS)}")
    kw["groups"] = layout_groups(data) if by_layout else None
    rows = [centre_one(data, c, **kw) if f == "centre" else probe_one(data, f, c, **kw)
            for f in fusions for c in cameras]
    _, test_rows = split_frames(data.dataset, kw.get("train_episodes", TRAIN_EPISODES))
    keep = phase_masks(data.dataset).repeat_interleave(2, dim=1)  # (N, 4)
    floors = {c: patch_floor(data, c, test_rows, keep) for c in cameras}
    df = pd.DataFrame([r | floors[r["camera"]] for r in rows])
    df.insert(2, "overrides", " ".join(overrides))
    df.insert(3, "tokens", tokens)
    return df


def write_table(df: pd.DataFrame, out: Path, stem: str) -> None:
    """``out/<stem>.csv`` and ``.json`` (the folder is made)."""
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / f"{stem}.csv", index=False)
    (out / f"{stem}.json").write_text(json.dumps(df.to_dict(orient="records"), indent=1))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.localise", description=__doc__.split("\n")[0])
    p.add_argument("run", help="a run directory (runs/<name>)")
    p.add_argument("--fusions", default="otter,dfp",
                   help=f"comma-separated, of {', '.join(FUSIONS)} (centre: nothing learned but a ridge)")
    p.add_argument("--cameras", default=None, help="comma-separated (default: every cached camera)")
    p.add_argument("--train-episodes", type=int, default=TRAIN_EPISODES)
    p.add_argument("--steps", type=int, default=STEPS)
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="a config override for the probe's fresh perception modules (repeatable), e.g. "
                        "policy.pos_scale=0.25")
    p.add_argument("--by-layout", action="store_true",
                   help="split each error by what else has the target's colour: " + ", ".join(LAYOUT_GROUPS))
    p.add_argument("--tokens", default="all", choices=TOKENS,
                   help="the text tokens whose Eq. 4 rows the pooler reads: all (the policy's), the end "
                        "token only, or all but the target's colour word (its row averages every object of "
                        "that colour)")
    p.add_argument("--out", default=None, help="output folder (default: <run>/localise)")
    a = p.parse_args(argv)
    previous = torch.get_num_threads()  # restored: an in-process caller (tests, notebooks) keeps its own
    torch.set_num_threads(a.threads)
    try:
        df = localise(a.run, fusions=[f for f in a.fusions.split(",") if f],
                      cameras=[c for c in a.cameras.split(",") if c] if a.cameras else None,
                      overrides=a.overrides, by_layout=a.by_layout, tokens=a.tokens,
                      train_episodes=a.train_episodes,
                      steps=a.steps, batch_size=a.batch_size, seed=a.seed)
    except LocaliseError as e:
        raise SystemExit(f"localise: {e}") from None
    finally:
        torch.set_num_threads(previous)
    stem = "-".join(["localise", *(o.replace("=", "_") for o in a.overrides)]
                    + ([f"tokens_{a.tokens}"] if a.tokens != "all" else [])
                    + ([f"steps_{a.steps}"] if a.steps != STEPS else [])
                    + ([f"train_episodes_{a.train_episodes}"] if a.train_episodes != TRAIN_EPISODES else []))
    write_table(df, Path(a.out) if a.out else Path(a.run) / "localise", stem)  # one file per setting
    suffixes = ("_cm", "_train_cm", "_mean_guess_cm", "_patch_floor_cm")
    cols = ["fusion", "camera", "overrides", "tokens"] + [f"{t}{s}" for t in TARGETS for s in suffixes]
    if a.by_layout:
        cols += [f"object_cm_{tag}" for tag in LAYOUT_GROUPS]
    print(df[cols + ["seconds"]].to_string(index=False))
    r = df.iloc[0]
    print(f"(new layouts: {int(r['object_frames'])} approach frames for the object, "
          f"{int(r['container_frames'])} for the container; wrist: xy relative to the gripper; "
          "patch_floor: the error of naming the patch that holds the target's centre, primary camera)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
