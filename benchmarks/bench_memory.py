"""Peak memory of training (batch 64) and evaluation (8 envs), and its growth with dataset size.

    python -m benchmarks.bench_memory [--sizes 20,80]

Each measurement runs in a fresh subprocess so that its peak RSS is its own. Training reads a synthetic
memmap dataset of N episodes through the trainer's BatchSource (pixels stay on disk; the feature cache is
memmapped too), so its peak RSS should stay flat as N grows; evaluation holds 8 envs and the policy.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

from benchmarks.common import REPO, machine, table

TRAIN = r"""
import json, sys, tempfile, numpy as np, torch
from pathlib import Path
from benchmarks.common import compose, peak_rss_mb
from benchmarks.bench_train import make_dataset, step_fn
from otter_exp.data.augment import AugmentParams
from otter_exp.data.cache import build_cache
from otter_exp.models.build import build_policy
from otter_exp.models.encoders import build_encoder
from otter_exp.training.batches import BatchSource
from otter_exp.training.optim import make_optimizer
episodes = int(sys.argv[1])
cfg = compose(["encoder=emb_small", "encoder.pretrained=none"])
cams = sorted(cfg.data.cameras)
enc = build_encoder(cfg.encoder, cfg.ablation).eval()
policy = build_policy(cfg, encoder=enc)
opt = make_optimizer(policy, cfg.train)
with tempfile.TemporaryDirectory() as tmp:
    ds = make_dataset(Path(tmp), cams, int(cfg.encoder.image_size), episodes, 60)
    cache = build_cache(enc, ds, root=tmp, encoder_name="bench", readout=enc.readout, views=2,
                        augment=AugmentParams.from_train_cfg(cfg.train), progress=False, log=lambda *_: None)
    base = peak_rss_mb()
    with torch.no_grad():
        text = enc.encode_text(sorted(set(ds.instructions)))
    src = BatchSource(ds, context=int(cfg.policy.context), horizon=int(cfg.policy.horizon), batch_size=64,
                      cameras=cams, text=text, text_instructions=sorted(set(ds.instructions)), cache=cache)
    step = step_fn(policy, opt, src, enc, torch.Generator().manual_seed(0), cams, False)
    for _ in range(5):
        step()
    ds_mb = sum(f.stat().st_size for f in Path(ds.path).rglob("*") if f.is_file()) / 2**20
    print(json.dumps({"frames": len(ds), "dataset_mb": ds_mb, "cache_mb": cache.nbytes / 2**20,
                      "peak_rss_mb": peak_rss_mb()}))
"""

EVAL = r"""
import json
from benchmarks.bench_rollout import policy_rate
from benchmarks.common import compose, peak_rss_mb
cfg = compose(["encoder=emb_small", "encoder.pretrained=none"])
policy_rate(cfg, "pnp_train", 8, 10)
print(json.dumps({"peak_rss_mb": peak_rss_mb()}))
"""


def run(code: str, *args: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", code, *args], cwd=REPO, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="20,80", help="dataset sizes in episodes (60 steps each)")
    args = ap.parse_args(argv)
    print(f"machine: {machine()}")
    rows = []
    for n in map(int, args.sizes.split(",")):
        r = run(TRAIN, str(n))
        rows.append(
            {
                "job": "train, batch 64",
                "episodes": n,
                "frames": r["frames"],
                "dataset MB": f"{r['dataset_mb']:.0f}",
                "cache MB": f"{r['cache_mb']:.0f}",
                "peak RSS MB": f"{r['peak_rss_mb']:.0f}",
            }
        )
        print(table(rows[-1:], list(rows[-1])), flush=True)
    r = run(EVAL)
    rows.append(
        {
            "job": "eval, 8 envs",
            "episodes": "",
            "frames": "",
            "dataset MB": "",
            "cache MB": "",
            "peak RSS MB": f"{r['peak_rss_mb']:.0f}",
        }
    )
    print()
    print(table(rows, list(rows[0])))
    return rows


if __name__ == "__main__":
    main()
