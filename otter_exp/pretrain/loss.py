"""Contrastive loss with several positives per row and column.

Why: a caption like "the red cube" is true of every image in the batch that shows a red cube.
Standard CLIP loss would push those images away from it; here each row's (column's) positives are
all entries the ``positive`` matrix marks, and the loss is -log of the softmax mass on them
(with one positive per row it reduces to CLIP's loss).
"""

from __future__ import annotations

import torch


def multi_positive_loss(
    image_emb: torch.Tensor, text_emb: torch.Tensor, logit_scale: torch.Tensor, positive: torch.Tensor
) -> torch.Tensor:
    """image_emb (B, D), text_emb (C, D), both L2-normalised; positive (B, C) bool. Scalar loss.

    ``logit_scale`` is the log of the inverse temperature (open_clip's parametrisation).
    """
    if positive.shape != (image_emb.shape[0], text_emb.shape[0]):
        raise ValueError(
            f"positive {tuple(positive.shape)} does not match ({image_emb.shape[0]}, {text_emb.shape[0]})"
        )
    if not positive.any(1).all() or not positive.any(0).all():
        raise ValueError("every image and every caption needs at least one positive")
    logits = logit_scale.exp() * image_emb @ text_emb.T  # (B, C)
    neg_inf = torch.finfo(logits.dtype).min
    pos_logits = logits.masked_fill(~positive, neg_inf)
    i2t = torch.logsumexp(logits, 1) - torch.logsumexp(pos_logits, 1)  # (B,)
    t2i = torch.logsumexp(logits, 0) - torch.logsumexp(pos_logits, 0)  # (C,)
    return 0.5 * (i2t.mean() + t2i.mean())
