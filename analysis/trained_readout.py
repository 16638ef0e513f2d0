"""Does the trained policy use what its features hold? Reads where things are from the run's *trained*
camera tokens, next to what a fresh probe (``analysis.localise``) reads from the same features.

A frozen ridge head on the trained policy's camera token (Eq. 4 or the ablation's fusion, then the
camera pooler, with the run's weights) regresses the target object's and container's table xy (wrist:
relative to the gripper). The tokens are read on the frames of ``--layouts RUN2``'s dataset and
cache (default: the run's own), fitted on its first ``--train-episodes`` episodes and tested on the
rest. A policy trained on N demos has seen the layouts of episodes 0..N-1 of any larger dataset of
the same data seed (demo i's layout depends on i only), so pointing ``--layouts`` at a run with more
demos and fitting on N tests the trained readout on layouts the policy never saw. If this readout is
as good as the fresh probe, the policy extracts what the features hold and the limit is the features;
if it is much worse, the policy's training is.

    python -m analysis.trained_readout runs/<run> [--layouts runs/<run with more demos>] [--train-episodes N]

writes <run>/localise/trained-<layouts run name>.csv and .json and prints the table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd
import torch

from analysis.localise import (
    TARGETS,
    LocaliseError,
    RunData,
    _features,
    labels,
    open_run,
    phase_masks,
    split_frames,
    write_table,
)


def tokens(policy, data: RunData, camera: str, rows: torch.Tensor) -> torch.Tensor:
    """(M,) dataset rows -> (M, W) the trained policy's camera token for those frames."""
    cache, ds = data.cache, data.dataset
    frame_text = cache.text_index(ds.episodes["instruction"].astype(str).tolist())[ds.td["episode"]]
    out = []
    with torch.no_grad():
        for chunk in rows.split(1024):
            ti = frame_text[chunk]
            out.append(policy.camera_token(camera, _features(cache, chunk, camera), cache.text[ti],
                                           cache.text_mask[ti]).double())
    return torch.cat(out) if out else torch.zeros(0, 0, dtype=torch.float64)


def ridge(x: torch.Tensor, y: torch.Tensor, lam: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Standardised ridge regression with a bias: -> (mean, std, weights) so that
    ``pred = cat((x - mean) / std, 1) @ weights``."""
    mu, sd = x.mean(0), x.std(0).clamp_min(1e-6)
    z = torch.cat([(x - mu) / sd, torch.ones(len(x), 1, dtype=x.dtype)], dim=1)  # (M, W + 1)
    reg = lam * torch.eye(z.shape[1], dtype=x.dtype)
    reg[-1, -1] = 0.0  # the bias is not shrunk
    return mu, sd, torch.linalg.solve(z.T @ z + reg, z.T @ y)


def predict(x: torch.Tensor, fit: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> torch.Tensor:
    mu, sd, w = fit
    return torch.cat([(x - mu) / sd, torch.ones(len(x), 1, dtype=x.dtype)], dim=1) @ w


def readout(policy, data: RunData, camera: str, *, train_episodes: int, lam: float = 100.0) -> dict:
    """Errors (cm) of a ridge head on the trained camera token: on the fitting layouts, on the others,
    and guessing the fitting layouts' mean, per target, over the frames where the target is to be found."""
    if camera not in policy.cameras:
        raise LocaliseError(f"the policy reads cameras {list(policy.cameras)}, not {camera!r}")
    if camera not in data.cache.patches:
        raise LocaliseError(f"camera {camera!r} is not in the cache of the --layouts run")
    ds = data.dataset
    fit_rows, new_rows = split_frames(ds, train_episodes)
    y = labels(ds, camera).double()  # (N, 4)
    masks = phase_masks(ds)  # (N, 2)
    out = {"camera": camera, "fit_episodes": train_episodes, "ridge": lam}
    for i, name in enumerate(TARGETS):
        rf, rn = fit_rows[masks[fit_rows, i]], new_rows[masks[new_rows, i]]  # approach frames only
        xy = slice(2 * i, 2 * i + 2)
        xf, xn = tokens(policy, data, camera, rf), tokens(policy, data, camera, rn)
        head = ridge(xf, y[rf, xy], lam)
        err_fit = (predict(xf, head) - y[rf, xy]).norm(dim=-1) * 100  # (M,) cm
        err_new = (predict(xn, head) - y[rn, xy]).norm(dim=-1) * 100
        guess = (y[rf, xy].mean(0)[None] - y[rn, xy]).norm(dim=-1) * 100
        out.update({f"{name}_frames": len(rn), f"{name}_cm": round(float(err_new.mean()), 2),
                    f"{name}_median_cm": round(float(err_new.median()), 2),
                    f"{name}_train_cm": round(float(err_fit.mean()), 2),
                    f"{name}_mean_guess_cm": round(float(guess.mean()), 2)})
    return out


def main(argv: list[str] | None = None) -> int:
    from otter_exp.evaluation.load import load_policy
    from otter_exp.runtime.checkpoint import CheckpointError

    p = argparse.ArgumentParser(prog="python -m analysis.trained_readout", description=__doc__.split("\n")[0])
    p.add_argument("run", help="a trained run directory (runs/<name>)")
    p.add_argument("--layouts", default=None, help="the run whose dataset and feature cache are read "
                                                   "(default: the run itself); same encoder")
    p.add_argument("--train-episodes", type=int, default=None,
                   help="episodes the head is fitted on (default: the run's own number of demos)")
    p.add_argument("--ridge", type=float, default=100.0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="output folder (default: <run>/localise)")
    a = p.parse_args(argv)
    previous = torch.get_num_threads()
    torch.set_num_threads(a.threads)
    try:
        try:
            policy, cfg, _ = load_policy(a.run, device="cpu")
        except (CheckpointError, FileNotFoundError) as e:
            raise LocaliseError(f"{a.run}: {e}") from None
        data = open_run(a.layouts or a.run)
        if data.cfg.encoder.name != cfg.encoder.name:
            raise LocaliseError(f"--layouts {a.layouts} cached encoder {data.cfg.encoder.name!r} features; "
                                f"the policy reads {cfg.encoder.name!r}")
        n = a.train_episodes or sum(int(m.episodes) for m in cfg.data.mixture)
        total = len(data.dataset.episodes)
        if n >= total:
            raise LocaliseError(f"fitting on {n} episodes leaves no new layouts in the {total}-episode "
                                "dataset read: pass --layouts <a run with more demos of the same data "
                                "seed>, or a smaller --train-episodes")
        df = pd.DataFrame([readout(policy, data, c, train_episodes=n, lam=a.ridge) for c in policy.cameras])
    except LocaliseError as e:
        raise SystemExit(f"trained_readout: {e}") from None
    finally:
        torch.set_num_threads(previous)
    out = Path(a.out) if a.out else Path(a.run) / "localise"
    write_table(df, out, f"trained-{Path(a.layouts or a.run).name}")
    print(df.to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
