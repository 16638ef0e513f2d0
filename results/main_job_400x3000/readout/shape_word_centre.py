# ruff: noqa: E402, E501, UP031  (a diagnostic kept as it was run)
"""Diagnostic of 2026-12-21 (kept as run): Eq. 4 attention centre of each token on a run's cached frames,
mapped to table xy by a cubic ridge; split by same-colour object / container. Usage:
    python results/main_job_400x3000/readout/shape_word_centre.py <run> <1/tau>
"""

import sys

import numpy as np
import torch

sys.path.insert(0, ".")  # run from the repository root
from analysis.localise import _features, labels, open_run, phase_masks, split_frames

run = sys.argv[1]
scale = float(sys.argv[2]) if len(sys.argv) > 2 else 19.5
cam = sys.argv[3] if len(sys.argv) > 3 else "primary"
d = open_run(run)
ds, cache = d.dataset, d.cache
tr, te = split_frames(ds, 180)
y = labels(ds, cam)[:, :2]
m = phase_masks(ds)[:, 0]
tr, te = tr[m[tr]], te[m[te]]
frame_text = cache.text_index(ds.episodes["instruction"].astype(str).tolist())[ds.td["episode"]]
g = 12
rows_, cols_ = torch.meshgrid(torch.arange(g).float(), torch.arange(g).float(), indexing="ij")
coords = torch.stack([rows_.flatten(), cols_.flatten()], 1)  # (N, 2)


def centres(rows):
    out = []
    for ch in rows.split(1024):
        fv = _features(cache, ch, cam)  # (M, N, D)
        ti = frame_text[ch]
        fl = cache.text[ti].float()  # (M, K, D)
        a = (scale * torch.einsum("mkd,mnd->mkn", fl, fv)).softmax(-1)
        c = a @ coords  # (M, K, 2)
        am = coords[a.argmax(-1)]  # (M, K, 2)
        out.append(torch.cat([c, am], -1))
    return torch.cat(out)


Ctr, Cte = centres(tr), centres(te)
K = Ctr.shape[1]
tok = cache.text_mask
print("K", K, "frames", len(tr), len(te))


def poly(c):  # c (M, 2) -> quadratic features
    x, z = c[:, :1] / g, c[:, 1:] / g
    return torch.cat([torch.ones_like(x), x, z, x * x, z * z, x * z, x**3, z**3, x * x * z, x * z * z], 1)


def fit_eval(Ftr, Fte, lam=1e-3):
    A = Ftr.double()
    w = torch.linalg.solve(A.T @ A + lam * torch.eye(A.shape[1], dtype=A.dtype), A.T @ y[tr].double())
    e = ((Fte.double() @ w) - y[te].double()).norm(dim=-1) * 100
    ef = ((A @ w) - y[tr].double()).norm(dim=-1) * 100
    return float(e.mean()), float(e.median()), float(ef.mean())


guess = (y[tr].mean(0) - y[te]).norm(dim=-1).mean() * 100
print(f"guess-the-mean {guess:.2f} cm")
# which token index holds the object words? report per token position (first instruction template varies)
# Use token role: find colour/shape positions per instruction from the text strings
res = []
for k in range(min(K, 14)):
    if tok[frame_text[tr], k].float().mean() < 0.99:
        continue
    for kind, sl in (("soft", slice(0, 2)), ("argmax", slice(2, 4))):
        mn, md, fit = fit_eval(poly(Ctr[:, k, sl]), poly(Cte[:, k, sl]))
        res.append((k, kind, mn, md, fit))
for r in sorted(res, key=lambda r: r[2])[:12]:
    print("token %d %s: new %.2f (median %.2f) fit %.2f" % r)
# all tokens' soft centres together (linear + quadratic per token)
F = lambda C: torch.cat([poly(C[:, k, 0:2]) for k in range(K)], 1)
print("all tokens soft, ridge: new %.2f (median %.2f) fit %.2f" % fit_eval(F(Ctr), F(Cte), 1e-1))
COLOURS = {
    "red",
    "green",
    "blue",
    "yellow",
    "purple",
    "orange",
    "gray",
    "black",
    "tan",
    "white",
    "pink",
    "brown",
    "cyan",
}
instr = cache.instructions if hasattr(cache, "instructions") else None
inst_list = ds.episodes["instruction"].astype(str).tolist()
uniq = {}
for s in inst_list:
    if s in uniq:
        continue
    w = s.split()
    ci = next(i for i, x in enumerate(w) if x in COLOURS)
    uniq[s] = (1 + ci, 2 + ci)
ep = ds.td["episode"]
role = torch.tensor([uniq[inst_list[int(e)]] for e in ep])  # (N, 2) colour, shape token index


def pick(C, rows, r):
    idx = role[rows, r]
    return C[torch.arange(len(rows)), idx]


for r, name in ((0, "colour word"), (1, "shape word")):
    for kind, sl in (("soft", slice(0, 2)), ("argmax", slice(2, 4))):
        a, b = pick(Ctr, tr, r)[:, sl], pick(Cte, te, r)[:, sl]
        A = poly(a).double()
        w = torch.linalg.solve(A.T @ A + 1e-3 * torch.eye(A.shape[1], dtype=A.dtype), A.T @ y[tr].double())
        e = ((poly(b).double() @ w) - y[te].double()).norm(dim=-1) * 100
        far = e > 8
        print(
            f"{name} {kind}: new mean {e.mean():.2f} median {e.median():.2f}; >8cm {far.float().mean():.2f}; "
            f"mean of the rest {e[~far].mean():.2f}"
        )
# both role tokens' soft centres together
F2 = lambda C, rows: torch.cat([poly(pick(C, rows, 0)[:, :2]), poly(pick(C, rows, 1)[:, :2])], 1)
print("colour+shape soft: new %.2f (median %.2f) fit %.2f" % fit_eval(F2(Ctr, tr), F2(Cte, te), 1e-2))
# split by same-colour distractor (layouts rebuilt from task and seed)
from analysis.layouts import layout_facts
from otter_exp.envs.episode import TabletopTaskEnv
from otter_exp.factories import env_kwargs

env = TabletopTaskEnv("pnp_train", **env_kwargs(d.cfg))
same = []
for r in ds.episodes.itertuples():
    try:
        same.append(layout_facts(env, r.task_id, r.seed, r.instruction)["same_colour"])
    except Exception as ex:
        print("layout", r.episode, ex)
        same.append(None)
env.close()
same_ep = torch.tensor([bool(s) for s in same])
print("episodes with a same-colour distractor", same_ep.float().mean().item())
sc = same_ep[ep[te]]
a, b = pick(Ctr, tr, 1)[:, :2], pick(Cte, te, 1)[:, :2]
A = poly(a).double()
w = torch.linalg.solve(A.T @ A + 1e-3 * torch.eye(A.shape[1], dtype=A.dtype), A.T @ y[tr].double())
e = ((poly(b).double() @ w) - y[te].double()).norm(dim=-1) * 100
for v in (False, True):
    k = sc == v
    print(
        f"same colour {v}: frames {int(k.sum())} mean {e[k].mean():.2f} median {e[k].median():.2f} >8cm {(e[k] > 8).float().mean():.2f}"
    )
step = ds.td["step"][te]
for lo, hi in ((0, 4), (4, 8), (8, 12), (12, 40)):
    k = (step >= lo) & (step < hi) & ~sc
    print(
        f"no same colour, steps {lo}-{hi}: frames {int(k.sum())} mean {e[k].mean():.2f} median {e[k].median():.2f} >8cm {(e[k] > 8).float().mean():.2f}"
    )
print("---- far frames without a same-colour distractor, by episode")
env = TabletopTaskEnv("pnp_train", **env_kwargs(d.cfg))
epte = ep[te]
rows = []
for e_id in torch.unique(epte[~sc]).tolist():
    k = epte == e_id
    fr = (e[k] > 8).float().mean().item()
    if fr > 0.3:
        r = ds.episodes.iloc[e_id]
        env.reset(task_index=int(r.task_id), episode_seed=int(r.seed))
        objs = [(o.color, o.shape) for o in env.layout.objects]
        xy = [env.scene.object_pose(i)[0][:2].round(2).tolist() for i in range(len(objs))]
        rows.append((e_id, round(fr, 2), round(e[k].mean().item(), 1), r.instruction, objs[1:], xy))
env.close()
print(len(rows), "episodes of", len(torch.unique(epte[~sc])))
for r in rows:
    print(r)
print("---- by same-colour container")
env = TabletopTaskEnv("pnp_train", **env_kwargs(d.cfg))
cc = []
ncont = []
for r in ds.episodes.itertuples():
    env.reset(task_index=int(r.task_id), episode_seed=int(r.seed))
    col = env.layout.objects[0].color
    cc.append(any(c.color == col for c in env.layout.containers))
    ncont.append(len(env.layout.containers))
env.close()
cc_ep = torch.tensor(cc)
print(
    "episodes with a container of the target's colour",
    cc_ep.float().mean().item(),
    "containers per layout",
    np.mean(ncont),
)
cct = cc_ep[ep[te]]
for a_, b_ in ((False, False), (False, True), (True, False), (True, True)):
    k = (sc == a_) & (cct == b_)
    if k.any():
        print(
            f"same-colour object {a_}, container {b_}: frames {int(k.sum())} mean {e[k].mean():.2f} median {e[k].median():.2f} >8cm {(e[k] > 8).float().mean():.2f}"
        )
