"""The attention-map figure (paper Figure 6, quantified in docs/encoder.md): similarity of a word's
text feature with every patch, softmax(f_l f_v^T / tau) over patches, for the same frames and words.

    python -m analysis.attention_maps [--encoder emb_small_conv] [--finetuned RUN_DIR] [--out DIR]

Columns: the frame, then one map per feature: the frozen encoder's X_attn (the paper's f_v) queried by
the phrase's mean word feature, by its shape word and by its end token (the per-token features Eq. 4
selects with), its X_out (the block output CLIP normally uses), its X_value (MaskCLIP), and, with
``--finetuned``, the encoder of a ``finetune_clip`` run (its trained weights come from the run's
checkpoint). Rows: scenes, the last two with a distractor of the named object's colour or shape; each
names one object of the scene, whose pixels are outlined, and the fraction of its map's mass on that
object is printed into the panel and written to ``mass_on_object_<encoder>.csv``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402

from analysis.plots import save_figure  # noqa: E402
from otter_exp.config import compose  # noqa: E402

SCENES = (  # (objects (color, shape, xy), which one the phrase names)
    (
        [
            ("red", "cube", (0.02, -0.10)),
            ("blue", "sphere", (0.06, 0.08)),
            ("yellow", "cylinder", (-0.08, 0.0)),
        ],
        0,
    ),
    (
        [
            ("green", "capsule", (0.04, 0.05)),
            ("pink", "cube", (-0.06, -0.08)),
            ("red", "sphere", (0.08, -0.05)),
        ],
        1,
    ),
    (
        [
            ("cyan", "block", (-0.02, 0.10)),
            ("purple", "cube", (0.06, -0.06)),
            ("orange", "sphere", (-0.08, -0.04)),
        ],
        0,
    ),
    (  # a same-colour distractor: only the shape word tells them apart (the policy's hardest layouts)
        [
            ("red", "cube", (-0.06, 0.04)),
            ("red", "sphere", (0.06, -0.04)),
            ("blue", "cylinder", (0.0, -0.10)),
        ],
        0,
    ),
    (  # a same-shape distractor: only the colour word does
        [
            ("green", "cylinder", (0.05, 0.06)),
            ("yellow", "cylinder", (-0.06, -0.02)),
            ("pink", "cube", (0.02, -0.10)),
        ],
        0,
    ),
)
QUERIES = ("words", "shape", "eot")  # the phrase's mean word feature, its last (shape) word, its EOT


def render_scenes(image_size: int):
    from otter_exp.envs.catalog import ObjectSpec
    from otter_exp.envs.scene import TabletopScene

    scene = TabletopScene(image_size=image_size)
    frames, masks, phrases = [], [], []
    for objects, named in SCENES:
        specs = [ObjectSpec(c, s, "large", xy, 0.3) for c, s, xy in objects]
        scene.place(specs, gripper_pos=(0.0, 0.0, 0.35))
        rgb, seg = scene.render("primary", segmentation=True)
        frames.append(rgb)
        masks.append(seg == named)
        phrases.append(f"the {objects[named][0]} {objects[named][1]}")
    scene.close()
    return np.stack(frames), np.stack(masks), phrases


def similarity_maps(encoder, frames: np.ndarray, phrases: list[str], tau: float = 0.01,
                    query: str = "words") -> np.ndarray:
    """(S, h, w) softmax over patches of one text feature of each phrase against f_v: the mean word
    feature (``words``), or one token as Eq. 4 uses them, the last word (``shape``: "the red cube" ->
    "cube") or the end token (``eot``)."""
    if query not in QUERIES:
        raise ValueError(f"query={query!r}: expected one of {', '.join(QUERIES)}")
    with torch.no_grad():
        f_v = encoder.encode_image(encoder.preprocess(torch.from_numpy(frames)))["patches"]  # (S, N, D)
        f_l, mask = encoder.encode_text(phrases)  # (S, K, D), (S, K)
        rows, eot = torch.arange(len(phrases)), mask.sum(1) - 1  # EOT: the last True of each row
        if query == "words":  # word tokens only: drop SOT (position 0) and EOT
            words = mask.clone()
            words[:, 0] = False
            words[rows, eot] = False
            q = (f_l * words[..., None]).sum(1) / words.sum(1, keepdim=True).clamp_min(1)  # (S, D)
        else:
            q = f_l[rows, eot - 1 if query == "shape" else eot]  # (S, D)
        q = q / q.norm(dim=-1, keepdim=True)
        logits = torch.einsum("sd,snd->sn", q, f_v) / tau  # (S, N)
        att = logits.softmax(-1)
    h, w = encoder.grid
    return att.view(len(phrases), h, w).numpy()


def mass_on_object(att: np.ndarray, mask: np.ndarray) -> float:
    """Fraction of the map's mass on patches that the object covers (mask resized to the grid)."""
    h, w = att.shape
    ph, pw = mask.shape[0] // h, mask.shape[1] // w
    cover = mask[: h * ph, : w * pw].reshape(h, ph, w, pw).mean((1, 3))  # (h, w) coverage in [0, 1]
    return float((att * (cover > 0.25)).sum())


def finetuned_encoder(run_dir: Path):
    """The encoder of a finetune_clip run, with the weights its checkpoint holds."""
    from otter_exp.config import load_run_config
    from otter_exp.models.encoders import build_encoder
    from otter_exp.models.policy import OtterPolicy
    from otter_exp.runtime.checkpoint import latest_checkpoint, load_policy_state

    cfg = load_run_config(run_dir)
    if not cfg.ablation.finetune_encoder:
        raise ValueError(f"{run_dir} is not a finetune_clip run (ablation={cfg.ablation.name})")
    ckpt = latest_checkpoint(run_dir / "checkpoints")
    if ckpt is None:
        raise FileNotFoundError(f"{run_dir} has no checkpoint")
    enc = build_encoder(cfg.encoder, cfg.ablation)
    policy = OtterPolicy(cfg.policy, cfg.ablation, enc.feature_dim, list(cfg.data.cameras), enc.grid, enc)
    policy.load_checkpoint_state(load_policy_state(ckpt))
    return policy.encoder.eval()


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--encoder", default="emb_small_conv")  # the default encoder
    ap.add_argument("--pretrained", default=None, help="override encoder.pretrained (e.g. none)")
    ap.add_argument("--finetuned", default=None, help="run directory of a finetune_clip run")
    ap.add_argument("--out", default="analysis/figures")
    args = ap.parse_args(argv)
    from otter_exp.models.encoders import build_encoder

    overrides = [f"encoder={args.encoder}"] + (
        [f"encoder.pretrained={args.pretrained}"] if args.pretrained else []
    )
    cfg = compose(overrides)
    frames, masks, phrases = render_scenes(cfg.encoder.image_size)
    columns = {}
    for readout, query, label in (
        ("attn", "words", "frozen $X_{attn}$"),
        ("attn", "shape", "$X_{attn}$, shape word"),
        ("attn", "eot", "$X_{attn}$, EOT"),
        ("out", "words", "frozen $X_{out}$"),
        ("value", "words", "frozen $X_{value}$"),
    ):
        enc = build_encoder({**dict(cfg.encoder), "readout": readout}, cfg.ablation).eval()
        columns[label] = similarity_maps(enc, frames, phrases, query=query)
    if args.finetuned:
        columns["finetuned"] = similarity_maps(finetuned_encoder(Path(args.finetuned)), frames, phrases)
    fig, axes = plt.subplots(
        len(phrases), 1 + len(columns), figsize=(2.1 * (1 + len(columns)), 2.2 * len(phrases))
    )
    axes = np.atleast_2d(axes)
    for i, phrase in enumerate(phrases):
        axes[i, 0].imshow(frames[i])
        axes[i, 0].contour(masks[i], levels=[0.5], colors="w", linewidths=0.8)
        axes[i, 0].set_title(f'"{phrase}"', fontsize=8)
        for j, (label, maps) in enumerate(columns.items(), start=1):
            axes[i, j].imshow(frames[i])
            axes[i, j].imshow(
                maps[i], cmap="jet", alpha=0.55, extent=(0, frames.shape[2], frames.shape[1], 0)
            )
            axes[i, j].set_title(
                f"{label}\nmass on object {mass_on_object(maps[i], masks[i]):.2f}", fontsize=7
            )
    for ax in axes.flat:
        ax.axis("off")
    fig.tight_layout()
    png = save_figure(fig, Path(args.out), f"attention_maps_{args.encoder}")
    masses = pd.DataFrame([
        {"phrase": p, **{label: round(mass_on_object(m[i], masks[i]), 3) for label, m in columns.items()}}
        for i, p in enumerate(phrases)
    ])
    masses.to_csv(png.parent / f"mass_on_object_{args.encoder}.csv", index=False)
    print(masses.to_string(index=False))
    print(f"wrote {png}")
    return png.parent


if __name__ == "__main__":
    main()
