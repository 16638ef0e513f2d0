"""Where does a policy's first grasp go? Replays a run's evaluated episodes up to the first grasp.

``episodes.csv`` says how far the first grasp was from the target; it does not say what the gripper
went for instead. This replays chosen episodes of a run's evaluation (same suite, task and layout
seed, the run's own trained policy, one env) until the policy first commands the gripper closed,
and names the nearest thing on the table at that moment: the target, a distractor of the target's
colour, of its shape, another distractor, a container, or nothing within ``--near`` metres. A failed
grasp that lands on a same-colour distractor is a selection failure (perception: shape); one that
lands on nothing, between objects, is a position failure (the readout or control).

    python -m analysis.grasps runs/<run> [--split train] [--failed-only] [--max 40] [--near 0.04]

writes <run>/grasps/grasps-<split>[-failed][-<reason>].csv and summary-<same>.json and prints the share
of each category. The replay is
checked against the evaluation: the replayed grasp distance is reported next to the recorded one.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd
import torch

CATEGORIES = ("target", "same_colour", "same_shape", "other_object", "container", "nothing")


class GraspsError(RuntimeError):
    """A run this diagnostic cannot replay: it names what is missing."""


def eval_episodes(run_dir: Path, select: str | None = None) -> pd.DataFrame:
    """The run's evaluated episodes (``newest_eval``), or a GraspsError."""
    return pd.read_csv(newest_eval(run_dir, select) / "episodes.csv")


def newest_eval(run_dir: Path, select: str | None = None) -> Path:
    """The folder of the evaluation to replay, as ``evaluation.results.find_eval`` picks it (the
    tables' rule): the run's latest finished one, or ``select`` (an eval name such as ``cpu``, a label
    such as ``cpu+exec_horizon=4``, or a folder name); a GraspsError naming the stage if none."""
    from otter_exp.evaluation.results import find_eval

    found = find_eval(run_dir, select)
    if found is None:
        which = f"finished evaluation {select!r}" if select else "finished evaluation (eval/*/episodes.csv)"
        raise GraspsError(f"{run_dir} has no {which}: run its evaluation (stage=eval) first")
    return found


def execution_of(eval_dir: Path) -> dict:
    """The execution overrides (eval.exec_horizon, ...) the evaluation in ``eval_dir`` ran with, so
    that the replay executes chunks as it did; {} for none (or an evaluation without a key file)."""
    from otter_exp.stages.evaluate import execution_overrides

    key_file = eval_dir / "eval_key.json"
    if not key_file.is_file():
        return {}
    return execution_overrides(json.loads(key_file.read_text()).get("eval", {}))


def classify(grip_xy: np.ndarray, objects: list, containers: list, near: float) -> tuple[str, float]:
    """(category, distance) of the nearest thing to grip_xy. ``objects``: [(xy, colour, shape)], the
    target first; ``containers``: [xy]. Nearest wins; beyond ``near`` metres it is "nothing"."""
    if not objects:
        raise ValueError("a layout without objects has no target to grasp")
    _, t_colour, t_shape = objects[0]
    cands = []
    for i, (xy, colour, shape) in enumerate(objects):
        if i == 0:
            cat = "target"
        elif colour == t_colour:
            cat = "same_colour"
        elif shape == t_shape:
            cat = "same_shape"
        else:
            cat = "other_object"
        cands.append((float(np.linalg.norm(grip_xy - xy)), cat))
    cands += [(float(np.linalg.norm(grip_xy - xy)), "container") for xy in containers]
    d, cat = min(cands)
    return (cat, d) if d <= near else ("nothing", d)


def act(policy, obs: dict, cameras) -> np.ndarray:
    """The policy's (10,) action for one env observation (a batch of one)."""
    batch = {("pixels", c): torch.from_numpy(obs["pixels"][c])[None] for c in cameras}
    batch["proprio"] = torch.from_numpy(obs["proprio"])[None]
    batch["state"] = torch.from_numpy(obs["state"])[None]
    return policy.select_action(batch)[0].numpy()


def replay_first_grasp(policy, cfg, row, near: float, to_end: bool = False) -> dict:
    """Run one episode of ``row`` (suite, task_index, seed) until the first closing command (``to_end``:
    on to the episode's end, with ``after_grasp``'s record of the carry and the release)."""
    from otter_exp.envs.episode import TabletopTaskEnv
    from otter_exp.envs.scoring import GRIP_CLOSED
    from otter_exp.factories import env_kwargs

    env = TabletopTaskEnv(row.suite, **env_kwargs(cfg))
    try:
        obs = env.reset(task_index=int(row.task_index), episode_seed=int(row.seed))
        if obs["instruction"] != row.instruction:
            raise GraspsError(f"episode {row.task}/{row.seed}: the replay's instruction "
                              f"{obs['instruction']!r} is not the evaluated {row.instruction!r} "
                              "(world changed since the evaluation?)")
        policy.reset([obs["instruction"]])
        names = [(o.color, o.shape) for o in env.layout.objects]
        out = {"suite": row.suite, "task": row.task, "seed": int(row.seed), "success": bool(row.success),
               "end_reason": row.end_reason, "grasp_xy_eval": float(row.grasp_xy)}
        for step in range(env.max_steps):
            action = act(policy, obs, env.cameras)
            if action[9] >= GRIP_CLOSED:
                grip = env.scene.gripper_pos()[:2].copy()
                live = [(env.scene.object_pose(i)[0][:2], c, s) for i, (c, s) in enumerate(names)]
                conts = [env.scene.container_pos(j)[:2] for j in range(len(env.layout.containers))]
                cat, d = classify(grip, live, conts, near)
                out.update(step=step, category=cat, nearest_m=round(d, 4),
                           target_m=round(float(np.linalg.norm(grip - live[0][0])), 4))
                if not to_end:
                    return out
                out.update(after_grasp(policy, env, action))
                return out
            r = env.step(action)
            obs = r.obs
            if r.terminated or r.truncated:
                break
        out.update(step=-1, category="never_closed", nearest_m=float("nan"), target_m=float("nan"))
        return out
    finally:
        env.close()


LIFT_M = 0.03  # the target counts as carried this far above where it rested


def after_grasp(policy, env, action) -> dict:
    """Step on from the first closing command to the episode's end: did the target leave the table,
    and when the carried target came down, was it released (the first opening command while lifted:
    gripper xy distance to the target container, to the nearest other one, and height then) or did it
    slip with the gripper closed? Separates a release in the wrong place from a grasp that does not hold."""
    from otter_exp.envs.scoring import GRIP_CLOSED

    rest_z = float(env.scene.object_pose(0)[0][2])
    rec = {"lifted": False, "release_step": -1, "release_container_m": float("nan"),
           "release_other_container_m": float("nan"), "release_z": float("nan"),
           "slipped": False, "end": ""}
    lifted = False
    while True:  # the env truncates at its max_steps
        r = env.step(action)
        if r.terminated or r.truncated:
            rec["end"] = env.end_reason
            break
        z = float(env.scene.object_pose(0)[0][2])
        if z > rest_z + LIFT_M:
            lifted = rec["lifted"] = True
        action = act(policy, r.obs, env.cameras)
        if lifted and rec["release_step"] < 0 and not rec["slipped"]:
            if action[9] < GRIP_CLOSED:
                g = env.scene.gripper_pos()
                d = [float(np.linalg.norm(g[:2] - env.scene.container_pos(j)[:2]))
                     for j in range(len(env.layout.containers))] or [float("nan")]
                rec.update(release_step=env.steps, release_container_m=round(d[0], 4),
                           release_other_container_m=round(min(d[1:]), 4) if len(d) > 1 else float("nan"),
                           release_z=round(float(g[2]), 4))
            elif z < rest_z + 0.01:
                rec["slipped"] = True  # back on the table with the fingers still commanded closed
    return rec


def summarise(df: pd.DataFrame) -> dict:
    """Share of each category among the replayed episodes, overall and for the failures."""
    cats = list(CATEGORIES) + ["never_closed"]
    res = {"episodes": int(len(df))}
    for name, part in (("all", df), ("failed", df[~df.success.astype(bool)])):
        n = len(part)
        shares = {c: (float((part.category == c).mean()) if n else float("nan")) for c in cats}
        res[name] = {"n": int(n), **shares}
    both = df.dropna(subset=["target_m", "grasp_xy_eval"])
    agree = np.abs(both.target_m - both.grasp_xy_eval) < 0.005
    res["replay_matches_eval"] = float(agree.mean()) if len(both) else float("nan")
    return res


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", help="a run directory with a final checkpoint and an evaluation")
    ap.add_argument("--split", default="train", help="train | unseen | all")
    ap.add_argument("--failed-only", action="store_true", help="replay only the failed episodes")
    ap.add_argument("--max", type=int, default=40, help="at most this many episodes (the first ones)")
    ap.add_argument("--near", type=float, default=0.04,
                    help="metres: farther than this from everything is 'nothing'")
    ap.add_argument("--reason", default=None,
                    help="replay only episodes that ended so, e.g. 'lifted and dropped'")
    ap.add_argument("--eval", default=None, dest="evaluation",
                    help="which evaluation to replay: an eval name (cpu), a label (cpu+exec_horizon=4) "
                         "or a folder name; default: the newest")
    ap.add_argument("--to-end", action="store_true",
                    help="replay on to each episode's end: carry, release place and height, slips")
    a = ap.parse_args(argv)
    if a.near <= 0 or a.max < 1:
        raise SystemExit("--near must be > 0 and --max >= 1")
    from otter_exp.evaluation.load import load_policy

    run_dir = Path(a.run)
    ev = newest_eval(run_dir, a.evaluation)
    eps = pd.read_csv(ev / "episodes.csv")
    if a.split != "all":
        eps = eps[eps.split == a.split]
    if a.failed_only:
        eps = eps[~eps.success.astype(bool)]
    if a.reason:
        eps = eps[eps.end_reason == a.reason]
    eps = eps.head(a.max)
    if eps.empty:
        raise SystemExit(f"no episodes of split {a.split!r} to replay in {run_dir}")
    torch.set_num_threads(1)
    policy, cfg, _ = load_policy(run_dir, device="cpu")
    policy.set_execution(**execution_of(ev))  # the replay executes chunks as that evaluation did
    rows = [replay_first_grasp(policy, cfg, r, a.near, a.to_end) for r in eps.itertuples()]
    df = pd.DataFrame(rows)
    out = run_dir / "grasps"
    out.mkdir(exist_ok=True)
    tag = a.split + ("-failed" if a.failed_only else "")
    tag += "-" + a.reason.replace(" ", "_") if a.reason else ""
    df.to_csv(out / f"grasps-{tag}.csv", index=False)
    summary = summarise(df)
    (out / f"summary-{tag}.json").write_text(json.dumps(summary, indent=1))
    print(df.groupby(["success", "category"]).size().to_string())
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
