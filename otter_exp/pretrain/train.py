"""The contrastive pretraining loop of the embedded encoder (CPU-sized, resumable by rerunning).

Why these choices: AdamW with decoupled weight decay on matrices only, linear warmup and a cosine
decay (the policy's ``training/optim.py``, with CLIP's embeddings exempt from decay and a floor of
``min_lr_ratio``), a learnable logit scale clipped at 100 (CLIP's recipe); the multi-positive loss of
loss.py on batches of twin pairs (data.py); with ``dense`` on, the dense objective of loss.py next to it (each
patch against the entity texts covering it, and Eq. 4's softmax mass of entity texts and of
instruction tokens on their patches), the stand-in for the dense alignment web-scale CLIP acquires
implicitly (docs/encoder.md). A wall-clock cap (``max_minutes``) stops a run early on a busy
machine; the log records where it stopped.
"""

from __future__ import annotations

import csv
import math
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from otter_exp.models.embedded import MODEL_NAMES, WordTokenizer, create_embedded, create_resized
from otter_exp.models.encoders import text_features
from otter_exp.pretrain.captions import LEVEL_P
from otter_exp.pretrain.data import BatchSampler, Corpus
from otter_exp.pretrain.dense_targets import SHAPE_MIN_COVER, SHAPE_TEXTS
from otter_exp.pretrain.loss import (
    attention_centre_loss,
    multi_positive_loss,
    patch_entity_loss,
    patch_mass_loss,
    patch_offset_loss,
)
from otter_exp.pretrain.readout import READOUTS, image_and_patches, preprocess
from otter_exp.training.optim import lr_factor, param_groups


@dataclass
class TrainSettings:
    model: str = "otter-emb-small"
    steps: int = 1000
    batch_size: int = 256
    lr: float = 5e-4
    min_lr_ratio: float = 0.02
    weight_decay: float = 0.1
    warmup_steps: int = 100
    grad_clip: float = 1.0
    p_single: float = 0.55  # share of single-object captions
    p_crop: float = 0.0  # share of twin groups zoomed on one object (data.BatchSampler)
    p_focus: float = 0.5  # share of single-object captions naming the object a twin changed
    level_p: tuple = LEVEL_P  # single-object caption levels: color+shape, shape, color, size+color+shape
    max_minutes: float | None = None
    dense: bool = False  # the dense objective (patch -> entity CE, Eq. 4 mass of entities and tokens)
    readout: str = "attn"  # the patch readout the dense objective trains (the paper's X_attn)
    dense_weight: float = 1.0  # patch -> entity cross-entropy
    mass_weight: float = 1.0  # Eq. 4 mass of each entity text on its patches
    token_weight: float = 1.0  # Eq. 4 mass of instruction tokens (object, container, EOT) on theirs
    # weight, within that term, of the shape-word and EOT queries whose object has a same-colour
    # object in view (DenseTargets.tok_twin): 1 weighs every query alike
    twin_weight: float = 1.0
    shape_weight: float = 1.0  # object patches against six shape classes
    # the instruction's shape word and EOT against the batch's (own colour, each shape) centroids of the
    # objects' patch features (word_shape_loss): the text side's shape where Eq. 4 reads the image side's
    word_shape_weight: float = 0.0
    # repainted copies per batch (recolour.py: every object in an off-catalog hue) and the weight of the
    # shape term on them (recolour_loss): shape that colour cannot answer
    recolour_images: int = 0
    recolour_weight: float = 1.0
    offset_weight: float = 0.0  # each patch's linear read of the offset to its entity's centroid
    centre_weight: float = 0.0  # Eq. 4's softmax-weighted patch centre against the named entity's centroid
    # "text": the texts "the cube", ...; "prototype": learned vectors; "linear": a linear head on each
    # object's pooled patch feature (image side, unnormalised logits) plus the text term
    shape_classes: str = "text"
    background_weight: float = 0.25  # weight of table-only patches in the cross-entropy
    threads: int = 2
    seed: int = 0
    log_every: int = 20
    # none (random init) | shipped | a safetensors path | another embedded model's name (its shipped
    # weights, position embeddings interpolated to this model's grid): fine-tune from those weights
    init: str = "none"


def progress(step: int, minutes: float, s: TrainSettings) -> float:
    """Fraction of the run done: by steps, or by wall clock when ``max_minutes`` comes first.

    Why the clock: on a shared 2-core machine the step rate varies several-fold; scheduling on the
    clock lets the cosine decay finish inside the budget instead of stopping at a high rate.
    """
    done = step / max(1, s.steps)
    if s.max_minutes:
        done = max(done, minutes / s.max_minutes)
    return min(1.0, done)


def lr_at(step: int, s: TrainSettings, minutes: float = 0.0) -> float:
    """Linear warmup over ``warmup_steps``, then cosine down to ``lr * min_lr_ratio`` at progress 1."""
    return s.lr * lr_factor(step, s.warmup_steps, s.steps, s.min_lr_ratio, progress(step, minutes, s))


NO_DECAY = ("embedding",)  # CLIP's token and position embeddings: exempt from weight decay
# the log's column order
DENSE_TERMS = ("ce", "mass", "tok", "shape", "offset", "centre", "word_shape", "recolour")


class DenseScales(torch.nn.Module):
    """The dense objective's own parameters, not shipped: learnable temperatures (log 1/tau, CLIP's
    parametrisation), one for the patch -> entity cross-entropy, one for Eq. 4's softmax mass (the
    policy learns its own Eq. 4 temperature), and six shape prototypes (S, D) for
    ``shape_classes="prototype"``, the linear offset read of the offset term (D -> 2) and the linear
    shape read of ``shape_classes="linear"`` (D -> S)."""

    def __init__(self, dim: int, init: float = 1 / 0.07):
        super().__init__()
        self.ce = torch.nn.Parameter(torch.tensor(math.log(init)))
        self.mass = torch.nn.Parameter(torch.tensor(math.log(init)))
        self.shape_proto = torch.nn.Parameter(torch.randn(len(SHAPE_TEXTS), dim) / math.sqrt(dim))
        self.offset = torch.nn.Linear(dim, 2)  # made after the above: their draws stay those of earlier runs
        self.shape_head = torch.nn.Linear(dim, len(SHAPE_TEXTS))  # made last, for the same reason


def shape_loss(model, patches, batch: dict, scales: DenseScales, s: TrainSettings,
               shape_cover: torch.Tensor | None = None) -> torch.Tensor:
    """Object patches against six shape classes; with prototypes, also each shape text against them.
    ``shape_cover`` (B, N, S) defaults to the batch's own (another is given for repainted copies).

    Why prototypes: measured in a 6-minute pilot, the embeddings of "the cube", "the sphere", ...
    stayed 0.98-1.00 cosine-similar, so a text-classed shape term sat at chance (loss 1.74, ln 6 =
    1.79): neither tower separated shape first. Learned prototypes give the patches a shape target
    that does not wait for the text tower, and a 6-way term pulls each shape text to its prototype."""
    cover = batch["dense"].shape_cover if shape_cover is None else shape_cover
    keep = cover.sum(-1) >= SHAPE_MIN_COVER  # (B, N) patches mostly showing an object
    if not keep.any():
        return patches.sum() * 0
    texts = model.encode_text(batch["shape_tokens"], normalize=True)  # (S, D)
    if s.shape_classes == "text":
        return patch_entity_loss(patches, texts, cover, scales.ce, weight=keep.float())
    if s.shape_classes == "linear":
        text = patch_entity_loss(patches, texts, cover, scales.ce, weight=keep.float())
        return text + object_shape_loss(patches, cover, scales.shape_head)
    proto = torch.nn.functional.normalize(scales.shape_proto, dim=-1)  # (S, D)
    vision = patch_entity_loss(patches, proto, cover, scales.ce, weight=keep.float())
    logits = scales.ce.exp() * texts @ proto.T  # (S, S)
    text = torch.nn.functional.cross_entropy(logits, torch.arange(len(texts)))
    return vision + text


def recolour_loss(model, batch: dict, scales: DenseScales, s: TrainSettings) -> torch.Tensor:
    """The shape term on the batch's repainted copies (recolour.py), on the patches and on the global
    embedding (against "the cube", ... : each copy's visible shapes are its positives).

    Why both: zero-shot shape is read from the global embedding, Eq. 4 selects from the patches; in the
    repainted copies neither can name the shape through the colour."""
    r = batch["recolour"]
    img, patches = image_and_patches(model, preprocess(r["images"], model), s.readout)  # (R, D), (R, N, D)
    term = shape_loss(model, patches, batch, scales, s, batch["dense"].shape_cover[r["rows"]])
    shown = r["shapes"].any(1)  # (R,)
    if shown.any():
        texts = model.encode_text(batch["shape_tokens"], normalize=True)  # (S, D)
        logits = model.logit_scale.exp() * img[shown] @ texts.T  # (R', S)
        pos = logits.masked_fill(~r["shapes"][shown], torch.finfo(logits.dtype).min)
        term = term + (torch.logsumexp(logits, 1) - torch.logsumexp(pos, 1)).mean()
    return term


def object_shape_loss(patches: torch.Tensor, shape_cover: torch.Tensor, head: torch.nn.Linear,
                      min_patches: float = 0.5) -> torch.Tensor:
    """Cross-entropy of a linear read of each object's pooled patch feature against its shape.

    Why: a linear probe on the shipped small's object features names the shape 0.29 of the time
    (chance 0.19; 0.37 for objects of 400+ px) and its text-classed shape term sat at chance: the
    contrastive and dense terms never made the image tower see shape. This asks for it directly,
    with free (unnormalised) logits that do not wait for the text tower's shape words to separate.
    patches (B, N, D); shape_cover (B, N, S) the fraction of each patch covered by objects of each
    shape; an (image, shape) pair counts when its objects cover >= ``min_patches`` patches. Scalar."""
    mass = shape_cover.sum(1)  # (B, S)
    keep = mass >= min_patches
    if not keep.any():
        return patches.sum() * 0
    pooled = torch.einsum("bns,bnd->bsd", shape_cover, patches) / mass.clamp_min(1e-6)[..., None]  # (B, S, D)
    labels = torch.arange(shape_cover.shape[-1]).expand_as(mass)[keep]  # (M,)
    return torch.nn.functional.cross_entropy(head(pooled[keep]), labels)


def word_shape_loss(q: torch.Tensor, tok_combo: torch.Tensor | None, patches: torch.Tensor,
                    combo_cover: torch.Tensor, scale: torch.Tensor, n_shapes: int = len(SHAPE_TEXTS),
                    min_patches: float = 0.5) -> torch.Tensor:
    """Each instruction word that names an object (shape word, EOT) against the batch's centroids of
    the objects' patch features of its colour, one per shape: pick its own shape among them, in Eq. 4's
    geometry (cosine x learnable 1/tau).

    Why: measured on the conv-stem encoder trained for shape, its objects' features name the shape
    0.60 of the time in the robot's frames, but the shape word's features of "move the red {shape}
    to ..." stay 0.89 cosine-similar across the six shapes (zero-shot shape word 0.28, chance 0.17),
    and the policy picks a same-colour distractor about half the time. All the candidates share the
    word's colour, so only shape separates them. The centroids are detached: the text side moves.
    (Against centroids of shape alone the words separated, 0.89 -> 0.29, but lost their colour:
    pointing with no distractor fell on robot-unseen objects; docs/encoder.md.)
    q (T, D) normalised token features; tok_combo (T,) COMBOS index or -1; patches (B, N, D);
    combo_cover (B, N, K) with K = colours x ``n_shapes``. Scalar."""
    if tok_combo is None or combo_cover is None:
        return q.sum() * 0
    mass = combo_cover.sum(1)  # (B, K)
    counted = (mass >= min_patches).to(patches.dtype)  # (B, K)
    pooled = torch.einsum("bnk,bnd->bkd", combo_cover, patches.detach()) / mass.clamp_min(1e-6)[..., None]
    centre = torch.nn.functional.normalize(torch.einsum("bk,bkd->kd", counted, pooled), dim=-1)  # (K, D)
    present = counted.sum(0) > 0  # (K,)
    k = tok_combo.clamp_min(0)  # (T,)
    colour = torch.arange(len(present), device=q.device) // n_shapes  # (K,)
    cand = present[None] & (colour[None] == (k // n_shapes)[:, None])  # (T, K) same colour, in the batch
    keep = (tok_combo >= 0) & present[k] & (cand.sum(1) >= 2)
    if not keep.any():
        return q.sum() * 0
    logits = (scale.exp() * q[keep] @ centre.T).masked_fill(~cand[keep], float("-inf"))  # (T', K)
    return torch.nn.functional.cross_entropy(logits, k[keep])


def dense_losses(model, patches: torch.Tensor, batch: dict, scales: DenseScales, s: TrainSettings) -> dict:
    """The dense terms for one batch; patches (B, N, D) the readout being trained."""
    d = batch["dense"]
    ent = model.encode_text(batch["entity_tokens"], normalize=True)  # (C, D)
    out = {"ce": patch_entity_loss(patches, ent, d.cover, scales.ce, s.background_weight)}
    zero = patches.sum() * 0
    out["mass"] = (
        patch_mass_loss(ent[d.ent_text], patches[d.ent_image], d.ent_on, scales.mass)
        if len(d.ent_text)
        else zero
    )
    if len(d.tok_pos):
        tokens = batch["instruction_tokens"]  # (B, L)
        f_l, _ = text_features(model, tokens, tokens.shape[1])  # (B, L, D)
        q = f_l[d.tok_image, d.tok_pos]  # (T, D)
        w = None
        if s.twin_weight != 1.0 and d.tok_twin is not None:
            w = torch.where(d.tok_twin, s.twin_weight, 1.0).to(patches.dtype)  # (T,)
        out["tok"] = patch_mass_loss(q, patches[d.tok_image], d.tok_on, scales.mass, w)
        out["centre"] = (attention_centre_loss(q, patches[d.tok_image], d.tok_centre, scales.mass,
                                               model.visual.grid_size[0]) if s.centre_weight else zero)
        words = s.word_shape_weight
        out["word_shape"] = (word_shape_loss(q, d.tok_combo, patches, d.combo_cover, scales.mass)
                             if words else zero)
    else:
        out["tok"] = out["centre"] = out["word_shape"] = zero
    offset = patch_offset_loss(patches, scales.offset, d.offset, d.offset_w) if s.offset_weight else zero
    out["offset"] = offset
    out["shape"] = shape_loss(model, patches, batch, scales, s) if s.shape_weight else zero
    out["recolour"] = recolour_loss(model, batch, scales, s) if s.recolour_images else zero
    return out


def _prefetch(sampler: BatchSampler, tokenizer: WordTokenizer, n: int):
    """Batches prepared in a thread while the model trains on the previous one."""
    q: queue.Queue = queue.Queue(maxsize=2)

    def work():
        for _ in range(n):
            b = sampler.sample()
            b["tokens"] = tokenizer(b["captions"])  # (B, L)
            if "dense" in b:
                b["entity_tokens"] = tokenizer(b["dense"].texts)  # (C, L)
                b["instruction_tokens"] = tokenizer(b["dense"].instructions)  # (B, L)
                b["shape_tokens"] = tokenizer(list(SHAPE_TEXTS))  # (S, L)
            q.put(b)

    threading.Thread(target=work, daemon=True).start()
    for _ in range(n):
        yield q.get()


def train(
    corpus: Corpus,
    s: TrainSettings,
    log_path: str | Path | None = None,
    tokenizer: WordTokenizer | None = None,
) -> tuple[torch.nn.Module, dict]:
    """Train ``s.model`` from ``s.init`` (random init by default) on ``corpus``. Returns (model,
    summary). Runs on ``s.threads`` torch threads and gives the caller its own thread count back."""
    previous = torch.get_num_threads()
    torch.set_num_threads(s.threads)
    try:
        return _train(corpus, s, log_path, tokenizer)
    finally:
        torch.set_num_threads(previous)


def _train(corpus: Corpus, s: TrainSettings, log_path, tokenizer) -> tuple[torch.nn.Module, dict]:
    torch.manual_seed(s.seed)
    tokenizer = tokenizer or WordTokenizer.load()
    if s.init in MODEL_NAMES and s.init != s.model:
        model = create_resized(s.model, s.init).float()
    else:
        model = create_embedded(s.model, pretrained=s.init).float()  # shipped weights are fp16
    size = model.visual.image_size[0]
    if corpus.image_size != size:
        raise ValueError(f"corpus images are {corpus.image_size} px but {s.model} takes {size} px")
    if s.readout not in READOUTS:
        raise ValueError(f"readout {s.readout!r} is not one of {', '.join(READOUTS)}")
    model.train()
    if s.shape_classes not in ("text", "prototype", "linear"):
        raise ValueError(f"shape_classes {s.shape_classes!r} is not one of text, prototype, linear")
    if s.word_shape_weight and not s.dense:
        raise ValueError("word_shape_weight is a term of the dense objective: it needs dense=true")
    if s.recolour_images and not s.dense:
        raise ValueError("recolour_images feeds the dense objective's shape term: it needs dense=true")
    if s.recolour_images < 0 or s.recolour_weight < 0:
        raise ValueError(f"train.recolour_images={s.recolour_images} and train.recolour_weight="
                         f"{s.recolour_weight} must be >= 0")
    if not s.twin_weight > 0:
        raise ValueError(f"train.twin_weight={s.twin_weight} must be > 0 (1 weighs every token query alike)")
    scales = DenseScales(model.visual.output_dim)
    groups = param_groups(model, s.weight_decay, NO_DECAY)
    if s.dense:
        groups[1]["params"] += list(scales.parameters())
    opt = torch.optim.AdamW(groups, lr=s.lr, betas=(0.9, 0.98), eps=1e-6)
    grid = model.visual.grid_size[0] if s.dense else None
    sampler = BatchSampler(
        corpus,
        s.batch_size,
        seed=s.seed,
        p_single=s.p_single,
        p_crop=s.p_crop,
        p_focus=s.p_focus,
        level_p=tuple(s.level_p),
        grid=grid,
        words=tokenizer.words,
        n_recolour=s.recolour_images,
    )
    max_scale = math.log(100.0)
    rows, t0, seen = [], time.time(), 0
    writer, fh = None, None
    if log_path is not None:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        fh = open(log_path, "w", newline="")
        writer = csv.writer(fh)
        writer.writerow(
            ["step", "loss", "i2t_acc", "logit_scale", "lr", "images_per_s", "minutes", "epoch"]
            + [f"dense_{k}" for k in DENSE_TERMS] + ["ce_scale", "mass_scale"]
        )
    step, stopped = 0, "steps"
    ema, dense_ema = None, {}
    for step, batch in enumerate(_prefetch(sampler, tokenizer, s.steps)):
        lr = lr_at(step, s, (time.time() - t0) / 60)
        for g in opt.param_groups:
            g["lr"] = lr
        x = preprocess(batch["images"], model)  # (B, 3, H, W)
        if s.dense:
            img, patches = image_and_patches(model, x, s.readout)  # (B, D), (B, N, D)
        else:
            img = model.encode_image(x, normalize=True)  # (B, D)
        txt = model.encode_text(batch["tokens"], normalize=True)  # (B, D)
        pos = batch["positive"]
        loss = multi_positive_loss(img, txt, model.logit_scale, pos)
        global_loss = loss.detach()
        if s.dense:
            dl = dense_losses(model, patches, batch, scales, s)
            loss = loss + s.dense_weight * dl["ce"] + s.mass_weight * dl["mass"] + s.token_weight * dl["tok"]
            loss = loss + s.shape_weight * dl["shape"] + s.word_shape_weight * dl["word_shape"]
            loss = loss + s.offset_weight * dl["offset"] + s.centre_weight * dl["centre"]
            loss = loss + s.recolour_weight * dl["recolour"]
            for k, v in dl.items():
                dense_ema[k] = v.item() if k not in dense_ema else 0.95 * dense_ema[k] + 0.05 * v.item()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), s.grad_clip)
        opt.step()
        with torch.no_grad():
            model.logit_scale.clamp_(0, max_scale)
            scales.ce.clamp_(0, max_scale)
            scales.mass.clamp_(0, max_scale)
            pred = (img @ txt.T).argmax(1)
            acc = pos[torch.arange(len(pred)), pred].float().mean().item()
        seen += len(x)
        ema = global_loss.item() if ema is None else 0.95 * ema + 0.05 * global_loss.item()
        minutes = (time.time() - t0) / 60
        if step % s.log_every == 0 or step == s.steps - 1:
            row = (
                [
                    step,
                    round(global_loss.item(), 4),
                    round(acc, 3),
                    round(model.logit_scale.exp().item(), 2),
                    f"{lr:.2e}",
                    round(seen / (minutes * 60 + 1e-9), 1),
                    round(minutes, 2),
                    sampler.epoch,
                ]
                + [round(dl[k].item(), 4) if s.dense else "" for k in DENSE_TERMS]
                + [
                    round(scales.ce.exp().item(), 2) if s.dense else "",
                    round(scales.mass.exp().item(), 2) if s.dense else "",
                ]
            )
            rows.append(row)
            if writer:
                writer.writerow(row)
                fh.flush()
        if s.max_minutes and minutes >= s.max_minutes:
            stopped = "max_minutes"
            break
    if fh:
        fh.close()
    model.eval()
    minutes = (time.time() - t0) / 60
    summary = {
        "steps_done": step + 1,
        "steps_planned": s.steps,
        "stopped_by": stopped,
        "images_seen": seen,
        "epochs": round(seen / len(corpus), 2),
        "minutes": round(minutes, 2),
        "train_images_per_s": round(seen / (minutes * 60), 1),
        "final_loss_ema": round(ema, 4),
        "logit_scale": round(model.logit_scale.exp().item(), 2),
    }
    if s.dense:
        summary["final_dense_ema"] = {k: round(v, 4) for k, v in dense_ema.items()}
        summary["dense_scales"] = {
            "ce": round(scales.ce.exp().item(), 2),
            "mass": round(scales.mass.exp().item(), 2),
        }
    return model, summary
