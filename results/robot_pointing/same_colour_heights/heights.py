"""Same-colour layouts: does the shape word pick the target over its twin as the wrist camera comes closer?

For the first 60 train-suite layouts (episode seeds 5000+) with a distractor of the target's colour, the
gripper is moved (physics, no policy) above the midpoint of the target and that twin, above the target
and above the twin, at 25, 18 and 12 cm, and each camera's frame is read as Eq. 4 reads it: the top patch
of the instruction's shape word (and EOT) against the encoder's patches, on the target or on the twin.

    MUJOCO_GL=egl python results/robot_pointing/same_colour_heights/heights.py [encoder] [--out DIR]
"""

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from analysis.robot_pointing import _role_positions, load_encoder
from otter_exp.envs.episode import TabletopTaskEnv
from otter_exp.models.encoders import text_features
from otter_exp.pretrain.corpus import label_fixtures
from otter_exp.pretrain.dense_targets import HIT_COVERAGE, coverage, on_patches
from otter_exp.pretrain.readout import patch_features, preprocess

HEIGHTS = (0.25, 0.18, 0.12)


def read(clip, size, readout, grid, env, f_l, pos, twins):
    rows = []
    for cam in ("primary", "wrist"):
        rgb, seg = env.scene.render(cam, size=size, segmentation=True)
        x = preprocess(torch.from_numpy(np.ascontiguousarray(rgb)[None]), clip)  # (1, 3, H, W)
        with torch.no_grad():
            fv = patch_features(clip, x, readout)[0]  # (N, D)
        on = on_patches(coverage(seg, [0], grid)[:, 0])
        twin_on = coverage(seg, twins, grid).max(1) >= HIT_COVERAGE
        for role in ("shape", "eot"):
            top = int((f_l[0, pos[role]] @ fv.T).argmax())
            rows.append(dict(cam=cam, role=role, hit=bool(on[top]), on_twin=bool(twin_on[top]),
                             target_px=int((seg == 0).sum()), twin_px=int((seg == twins[0]).sum())))
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("encoder", nargs="?", default="emb_small")
    ap.add_argument("--layouts", type=int, default=60)
    ap.add_argument("--out", default=str(Path(__file__).parent))
    a = ap.parse_args()
    torch.set_num_threads(1)
    clip, tok, readout, size = load_encoder(a.encoder)
    grid = clip.visual.grid_size[0]
    env = TabletopTaskEnv("pnp_train", seed=0, image_size=size, cameras=("primary", "wrist"))
    rows, n = [], 0
    try:
        for i in range(20 * a.layouts):
            obs = env.reset(task_index=i % len(env.suite), episode_seed=5000 + i)
            objs = [(o.color, o.shape) for o in env.layout.objects]
            twins = [j for j, o in enumerate(objs) if j and o[0] == objs[0][0]]
            if not twins:
                continue
            n += 1
            label_fixtures(env.scene)
            t_xy = env.scene.object_pose(0)[0][:2].copy()
            w_xy = env.scene.object_pose(twins[0])[0][:2].copy()
            rot = env.scene.gripper_rot().copy()
            tokens = tok([obs["instruction"]])
            f_l, _ = text_features(clip, tokens, tokens.shape[1])  # (1, L, D)
            pos = _role_positions(tok.words(obs["instruction"]), *objs[0])
            common = dict(episode_seed=5000 + i, target=" ".join(objs[0]), twin=" ".join(objs[twins[0]]))
            rows += [dict(common, place="start", h=np.nan, **r)
                     for r in read(clip, size, readout, grid, env, f_l, pos, twins)]
            for place, xy in (("mid", (t_xy + w_xy) / 2), ("target", t_xy), ("twin", w_xy)):
                for h in HEIGHTS:
                    env.scene.set_gripper_target(np.array([*xy, h]), rot, 0.0)
                    env.scene.step(400)
                    rows += [dict(common, place=place, h=h, **r)
                             for r in read(clip, size, readout, grid, env, f_l, pos, twins)]
            if n >= a.layouts:
                break
    finally:
        env.close()
    d = pd.DataFrame(rows)
    out = Path(a.out)
    d.to_csv(out / f"heights-{a.encoder}.csv", index=False)
    t = d.groupby(["cam", "role", "place", "h"], dropna=False).agg(
        n=("hit", "size"), on_target=("hit", "mean"), on_twin=("on_twin", "mean"),
        target_px=("target_px", "median"), twin_px=("twin_px", "median"))
    t.round(2).to_csv(out / f"summary-{a.encoder}.csv")
    print(f"{n} layouts with a same-colour distractor")
    print(t.round(2).to_string())


if __name__ == "__main__":
    main()
