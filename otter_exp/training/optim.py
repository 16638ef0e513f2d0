"""AdamW with the paper's settings and a linear-warmup cosine schedule (Table 5), for the policy and for
the encoder pretraining (``pretrain/train.py``).

Weight decay applies to weight matrices only: norms, biases and scalars such as the learnable softmax
temperature of Eq. 4 are excluded, since shrinking them toward zero changes what the model computes
rather than regularising it.
"""

from __future__ import annotations

import math

import torch

NO_DECAY_NAMES = ("tau", "temperature", "logit_scale")


def param_groups(model: torch.nn.Module, weight_decay: float,
                 no_decay_names: tuple[str, ...] = ()) -> list[dict]:
    """[decayed, not decayed] groups of the trainable parameters. ``no_decay_names``: substrings of a
    parameter's full name that also exempt it (CLIP's recipe exempts the token and position
    embeddings of the encoder pretraining)."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        leaf = name.rsplit(".", 1)[-1].lower()
        if (p.ndim < 2 or any(k in leaf for k in NO_DECAY_NAMES) or "norm" in name.lower()
                or any(k in name for k in no_decay_names)):
            no_decay.append(p)
        else:
            decay.append(p)
    if not decay and not no_decay:
        raise ValueError("the model has no trainable parameters")
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


def make_optimizer(model: torch.nn.Module, train_cfg) -> torch.optim.AdamW:
    return torch.optim.AdamW(param_groups(model, train_cfg.weight_decay), lr=train_cfg.lr)


def lr_factor(step: int, warmup: int, total: int, min_ratio: float = 0.0, done: float | None = None) -> float:
    """Multiplier of the base lr for the update taken at ``step`` (0-based): linear warmup over
    ``warmup`` steps, then cosine from 1 down to ``min_ratio``. ``done``: the fraction of the run done
    when it is not ``step / total`` (the encoder pretraining's wall-clock budget can end it first)."""
    if step < warmup:
        return (step + 1) / warmup
    if done is None:
        span = max(total - warmup, 1)
        progress = min((step - warmup) / span, 1.0)
    else:
        w = warmup / max(1, total)
        progress = min(1.0, max(0.0, (done - w) / max(1e-9, 1 - w)))
    return min_ratio + (1 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def make_scheduler(opt: torch.optim.Optimizer, train_cfg) -> torch.optim.lr_scheduler.LambdaLR:
    warmup, total = int(train_cfg.warmup_steps), int(train_cfg.steps)
    if total < 1 or warmup < 0:
        raise ValueError(f"train.steps={total} must be >= 1 and train.warmup_steps={warmup} >= 0")
    return torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, warmup, total))
