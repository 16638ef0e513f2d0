"""Diagnostic: evaluate a trained run with Eq. 4's 1/tau multiplied by K at inference (both cameras).

    python results/main_job_400x3000/tau_probe/eval_sharper.py RUN K [--episodes 8]

Why: with the learned 1/tau (~15 primary, ~9 wrist) the softmax over patches splits its mass between two
objects of similar similarity (a same-colour distractor), and the pooled token then points between them;
a sharper softmax commits to one. The weights are unchanged, so this asks whether committing helps a policy
trained with the softer selection. Writes RUN/tau_probe/k<K>/episodes.csv (the evaluator's own files).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import torch

from otter_exp.envs.tasks import get_suite
from otter_exp.evaluation.evaluator import evaluate, plan_episodes
from otter_exp.evaluation.load import load_policy
from otter_exp.factories import make_env_factory


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("k", type=float)
    ap.add_argument("--episodes", type=int, default=8)
    args = ap.parse_args()
    policy, cfg, ckpt = load_policy(args.run, device="cpu")
    with torch.no_grad():
        for name, p in policy.named_parameters():
            if name.startswith("extract.") and name.endswith("logit_scale"):  # Eq. 4 only
                p.add_(math.log(args.k))
                print(name, "1/tau ->", round(math.exp(p.item()), 2))
    splits = {"train": [(s, len(get_suite(s))) for s in cfg.tasks.train_suites],
              "unseen": [(s, len(get_suite(s))) for s in cfg.tasks.unseen_suites]}
    plan = plan_episodes(splits, episodes_per_task=args.episodes, seed=int(cfg.seed), videos_per_task=0)
    out = Path(args.run) / "tau_probe" / f"k{args.k:g}"
    episodes, summary = evaluate(policy, plan, make_env=make_env_factory(cfg), out_dir=out,
                                 eval_key={"checkpoint": str(ckpt), "k": args.k, "episodes": args.episodes},
                                 num_envs=int(cfg.eval.num_envs), cameras=sorted(cfg.data.cameras),
                                 max_steps=int(cfg.tasks.max_steps), device=torch.device("cpu"),
                                 video_format=cfg.eval.video_format, fps=float(cfg.tasks.control_hz))
    print(summary.to_string())


if __name__ == "__main__":
    main()
