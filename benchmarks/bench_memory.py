"""Peak memory of training (batch 64) and evaluation (8 envs), and its growth with dataset size.

    python -m benchmarks.bench_memory [--sizes 20,80,160]

Each measurement runs in a fresh subprocess so that its peak RSS is its own. For each dataset size N
(episodes of 60 steps, synthetic, memmapped) one subprocess writes the dataset and builds its feature
cache (the peak of that build is printed too), and a second one opens both and trains at batch 64
through the trainer's BatchSource: pixels stay on disk and the cache is memmapped, so the training peak
should stay flat as N grows. The current RSS at the end of training is split into anonymous memory
and file-backed pages: pages of the memmapped dataset and cache that training has read count in RSS
but are page cache (reclaimable, shared), so growth there is not growth of the process's own memory.
Evaluation holds 8 envs and the policy. The encoder is emb_small with seeded random weights, so both
subprocesses key the same cache.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile

from benchmarks.common import REPO, load, machine, table

TRAIN = r"""
import json, sys, numpy as np, torch
from pathlib import Path
from benchmarks.common import peak_rss_mb, rss_parts_mb
from otter_exp.config import compose
from benchmarks.bench_train import make_dataset, step_fn
from otter_exp.data.augment import AugmentParams
from otter_exp.data.cache import build_cache
from otter_exp.data.dataset import DemoDataset
from otter_exp.factories import make_policy
from otter_exp.models.encoders import build_encoder
from otter_exp.data.batches import BatchSource
from otter_exp.training.optim import make_optimizer
phase, episodes, root = sys.argv[1], int(sys.argv[2]), Path(sys.argv[3])
torch.set_num_threads(1)
torch.manual_seed(0)  # the same random encoder in both phases: the same cache key
cfg = compose(["encoder=emb_small", "encoder.pretrained=none"], check=True)
cams = sorted(cfg.data.cameras)
enc = build_encoder(cfg.encoder, cfg.ablation).eval()
if phase == "build":
    ds = make_dataset(root, cams, int(cfg.encoder.image_size), episodes, 60)
else:
    ds = DemoDataset.open(root / "demos")
cache = build_cache(enc, ds, root=root, encoder_name="bench", readout=enc.readout, views=2,
                    augment=AugmentParams.from_train_cfg(cfg.train), progress=False, log=lambda *_: None)
out = {"frames": len(ds), "cache_mb": cache.nbytes / 2**20,
       "dataset_mb": sum(f.stat().st_size for f in Path(ds.path).rglob("*") if f.is_file()) / 2**20}
if phase == "train":
    policy = make_policy(cfg, enc)
    opt = make_optimizer(policy, cfg.train)
    with torch.no_grad():
        text = enc.encode_text(sorted(set(ds.instructions)))
    src = BatchSource(ds, context=int(cfg.policy.context), horizon=int(cfg.policy.horizon), batch_size=64,
                      cameras=cams, text=text, text_instructions=sorted(set(ds.instructions)), cache=cache)
    step = step_fn(policy, opt, src, enc, torch.Generator().manual_seed(0), cams, False)
    for _ in range(5):
        step()
out["peak_rss_mb"] = peak_rss_mb()
out.update(rss_parts_mb())
print(json.dumps(out))
"""

EVAL = r"""
import json, torch
from benchmarks.bench_rollout import policy_rate
from benchmarks.common import peak_rss_mb
from otter_exp.config import compose
torch.set_num_threads(1)
cfg = compose(["encoder=emb_small", "encoder.pretrained=none"], check=True)
policy_rate(cfg, "pnp_train", 8, 20, 1)
print(json.dumps({"peak_rss_mb": peak_rss_mb()}))
"""


def run(code: str, *args: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", code, *args], cwd=REPO, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="20,80,160", help="dataset sizes in episodes (60 steps each)")
    args = ap.parse_args(argv)
    print(f"machine: {machine()}; {load()}")
    rows = []
    for n in map(int, args.sizes.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            built = run(TRAIN, "build", str(n), tmp)
            r = run(TRAIN, "train", str(n), tmp)
        rows.append(
            {
                "job": "train, batch 64",
                "episodes": n,
                "frames": r["frames"],
                "dataset MB": f"{r['dataset_mb']:.0f}",
                "cache MB": f"{r['cache_mb']:.0f}",
                "peak RSS MB": f"{r['peak_rss_mb']:.0f}",
                "end anon MB": f"{r.get('RssAnon', 0):.0f}",
                "end file-backed MB": f"{r.get('RssFile', 0):.0f}",
                "cache-build peak MB": f"{built['peak_rss_mb']:.0f}",
            }
        )
        print(table(rows[-1:], list(rows[-1])), flush=True)
    r = run(EVAL)
    rows.append({"job": "eval, 8 envs", "peak RSS MB": f"{r['peak_rss_mb']:.0f}"})
    train = [x for x in rows if x["job"].startswith("train")]
    print(f"\nall rows ({load()}):")
    print(table(rows, list(rows[0])))
    if len(train) > 1:
        lo, hi = train[0], train[-1]
        grow = float(hi["peak RSS MB"]) - float(lo["peak RSS MB"])
        disk = lambda x: float(x["dataset MB"]) + float(x["cache MB"])  # noqa: E731
        data = disk(hi) - disk(lo)
        print(
            f"training peak RSS grew {grow:+.0f} MB from {lo['frames']} to {hi['frames']} frames "
            f"while dataset + cache on disk grew {data:+.0f} MB"
        )
    return rows


if __name__ == "__main__":
    main()
