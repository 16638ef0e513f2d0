"""Open-loop error of a trained run on its own demonstrations: how far each predicted chunk action lies
from the expert's, in metres, by position within the chunk.

A policy that scores 0% in closed loop either fits its data and drifts (compounding error) or does not
fit it at all; this tells the two apart. Frames are encoded live, without augmentation, exactly as in
evaluation; labels are ``geometry.delta_action(proprio_t, target_{t+i})`` as in training.

python -m analysis.openloop runs/<run> [--episodes 20] [--stride 3] [--out DIR]
writes DIR/openloop.csv (one row per chunk index) and prints it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from otter_exp import geometry


def chunk_errors(policy, ds, episodes: list[int], stride: int = 3) -> pd.DataFrame:
    """-> one row per chunk index i: mean |pred - label| of translation (m) and gripper, mean |label|."""
    t_ctx, h = policy.context, policy.horizon
    pos, lab, grip = [], [], []
    for i in episodes:
        ep = ds.episode(i)
        n = ep["proprio"].shape[0]
        instr = [str(ds.episodes.iloc[i]["instruction"])]
        for t in range(0, n, stride):
            s = max(0, t - t_ctx + 1)
            obs = {"proprio": ep["proprio"][s : t + 1][None], "instruction": instr}  # (1, T', 10)
            for cam in policy.cameras:
                obs[("pixels", cam)] = ep["pixels", cam][s : t + 1][None]  # (1, T', H, W, 3)
            pred = policy.predict_action_chunk(obs)[0]  # (H, 10)
            idx = np.minimum(np.arange(t, t + h), n - 1)
            label = geometry.delta_action(ep["proprio"][t][None].expand(h, -1), ep["target"][idx])  # (H, 10)
            pos.append((pred[:, :3] - label[:, :3]).norm(dim=-1))
            lab.append(label[:, :3].norm(dim=-1))
            grip.append((pred[:, 9] - label[:, 9]).abs())
    pos_t, lab_t, grip_t = (torch.stack(x).double() for x in (pos, lab, grip))  # (M, H)
    return pd.DataFrame(
        {
            "chunk_index": np.arange(h),
            "pos_err_m": pos_t.mean(0).numpy(),
            "label_m": lab_t.mean(0).numpy(),
            "rel_err": (pos_t.mean(0) / lab_t.mean(0).clamp_min(1e-9)).numpy(),
            "grip_err": grip_t.mean(0).numpy(),
            "windows": len(pos),
        }
    )


def main(argv: list[str] | None = None) -> pd.DataFrame:
    from otter_exp.data.dataset import DemoDataset
    from otter_exp.evaluation.load import load_policy

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dir")
    ap.add_argument("--episodes", type=int, default=20, help="the first N demos of the run's dataset")
    ap.add_argument("--stride", type=int, default=3, help="every k-th step of each demo")
    ap.add_argument("--out", default=None, help="default: <run_dir>/analysis")
    args = ap.parse_args(argv)
    run = Path(args.run_dir)
    products = run / "products.json"
    if not products.is_file():
        raise SystemExit(f"{run} has no products.json: not a trained run directory")
    from otter_exp.runtime.appfiles import read_json

    ds = DemoDataset.open(read_json(products, "rerun the run's command to rewrite it")["collect"]["path"])
    policy, _, ckpt = load_policy(run, device="cpu")
    eps = list(range(min(args.episodes, ds.n_episodes)))
    df = chunk_errors(policy, ds, eps, stride=args.stride)
    out = Path(args.out) if args.out else run / "analysis"
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "openloop.csv", index=False)
    print(f"{ckpt} on {len(eps)} demos of {ds.path}")
    print(df.round(4).to_string(index=False))
    return df


if __name__ == "__main__":
    main()
