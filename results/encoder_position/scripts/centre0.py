"""One-off measurement of this folder (not part of the package, not tested).

The shape word's Eq. 4 centre on each demo's frame 0 and 5 (primary camera), mapped to table xy by a
quadratic least-squares fit on the first 300 demos, tested on the others.

    python results/encoder_position/scripts/centre0.py runs/<run with a 400-demo dataset and cache>
"""

import sys

import torch

sys.path.insert(0, ".")
from analysis.localise import labels, open_run  # noqa: E402
from otter_exp.envs.catalog import SHAPES  # noqa: E402
from otter_exp.models.embedded import WordTokenizer  # noqa: E402

data = open_run(sys.argv[1])
ds, cache = data.dataset, data.cache
tok, eps = WordTokenizer.load(), data.dataset.episodes
y = labels(ds, "primary")  # (N, 4)
rows, cols = torch.meshgrid(torch.arange(12), torch.arange(12), indexing="ij")
coords = torch.stack([cols.flatten(), rows.flatten()], 1).float() + 0.5  # (P, 2) x, y in patch units
for step in (0, 5):
    for scale in (14.3, 30.0, 100.0):
        feats, truth = [], []
        for e in range(len(eps)):
            row = eps.iloc[e]
            f = int(row["start"]) + step
            ins = str(row["instruction"])
            pos = 1 + [i for i, w in enumerate(tok.words(ins)) if w in SHAPES][0]  # SOT is token 0
            t = cache.text_index([ins])[0]
            attn = (scale * cache.text[t, pos].float() @ cache.patches["primary"][f, 0].float().T).softmax(-1)
            c = attn @ coords  # (2,)
            feats.append(torch.stack([c[0], c[1], c[0] ** 2, c[1] ** 2, c[0] * c[1], torch.tensor(1.0)]))
            truth.append(y[f, :2])
        x, t = torch.stack(feats).double(), torch.stack(truth).double()
        w = torch.linalg.lstsq(x[:300], t[:300]).solution
        err = (x[300:] @ w - t[300:]).norm(dim=-1) * 100
        fit = ((x[:300] @ w - t[:300]).norm(dim=-1) * 100).mean()
        print(f"step {step} 1/tau {scale}: new layouts mean {err.mean():.2f} cm, median {err.median():.2f}; "
              f"fit {fit:.2f}")
