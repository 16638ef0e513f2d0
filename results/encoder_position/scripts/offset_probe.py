"""One-off measurement of this folder (not part of the package, not tested).

How well a ridge read of the frozen X_attn patch features recovers each covered patch's offset to its
entity's centroid (the offset term's target), on 8 fresh batches of the pretraining corpus, 70/30 split.

    python results/encoder_position/scripts/offset_probe.py shipped|<weights.safetensors>
"""

import sys

import torch

sys.path.insert(0, ".")
from otter_exp.models.embedded import WordTokenizer, create_embedded  # noqa: E402
from otter_exp.pretrain.data import BatchSampler, Corpus  # noqa: E402
from otter_exp.pretrain.readout import image_and_patches, preprocess  # noqa: E402

torch.set_num_threads(1)
weights = sys.argv[1] if len(sys.argv) > 1 else "shipped"
model = create_embedded("otter-emb-small", pretrained=weights).float().eval()
tok = WordTokenizer.load()
sampler = BatchSampler(Corpus("data_cache/pretrain/train"), 128, seed=5, p_single=0.7, p_crop=0.3,
                       p_focus=0.75, level_p=(0.55, 0.25, 0.05, 0.15), grid=12, words=tok.words)
xs, ys = [], []
with torch.no_grad():
    for _ in range(8):
        b = sampler.sample()
        _, patches = image_and_patches(model, preprocess(b["images"], model), "attn")  # (B, N, D)
        keep = b["dense"].offset_w > 0
        xs.append(patches[keep])
        ys.append(b["dense"].offset[keep])
x, y = torch.cat(xs).double() * 96**0.5, torch.cat(ys).double()
n = len(x)
a = torch.cat([x, torch.ones(n, 1, dtype=x.dtype)], 1)
tr, te = slice(0, int(0.7 * n)), slice(int(0.7 * n), n)
w = torch.linalg.solve(a[tr].T @ a[tr] + torch.eye(a.shape[1], dtype=x.dtype), a[tr].T @ y[tr])
err = (a[te] @ w - y[te]).abs().sum(-1)
print(f"{weights}: {n} patches; reading 0: L1 {y[te].abs().sum(-1).mean():.2f}; ridge L1 {err.mean():.2f} "
      f"(median {err.median():.2f}) patch units")
