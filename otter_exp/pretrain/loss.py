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


def patch_entity_loss(
    patches: torch.Tensor,
    entity_emb: torch.Tensor,
    cover: torch.Tensor,
    logit_scale: torch.Tensor,
    background_weight: float = 0.25,
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """Cross-entropy of every patch against the batch's entity texts, with soft targets.

    patches (B, N, D) and entity_emb (C, D) L2-normalised; cover (B, N, C) the fraction of each patch
    each entity text covers (``entity_emb[0]`` is the table). A patch's target is its coverage
    normalised to sum 1; patches that only show the table count ``background_weight`` (they are
    most of the image). Every other entity text in the batch is a negative, among them the twin's
    changed object and distractors sharing a color or shape. ``weight`` (B, N), if given, replaces
    that weighting (e.g. the shape term: object patches only). Scalar loss.
    """
    if cover.shape != (*patches.shape[:2], entity_emb.shape[0]):
        raise ValueError(
            f"cover {tuple(cover.shape)} does not match patches {tuple(patches.shape[:2])} x "
            f"{entity_emb.shape[0]} entity texts"
        )
    mass = cover.sum(-1)  # (B, N) covered by some captioned entity (specks are not)
    keep = mass > 0
    if not keep.any():
        raise ValueError("no patch is covered by any entity text")
    target = cover / mass.clamp_min(1e-9)[..., None]  # (B, N, C)
    logits = logit_scale.exp() * patches @ entity_emb.T  # (B, N, C)
    ce = -(target * logits.log_softmax(-1)).sum(-1)  # (B, N)
    if weight is None:
        weight = torch.where(target[..., 0] > 0.999, background_weight, 1.0)  # (B, N)
    weight = weight * keep
    if not weight.sum() > 0:
        raise ValueError("every patch has zero weight")
    return (ce * weight).sum() / weight.sum()


def patch_mass_loss(
    queries: torch.Tensor, patches: torch.Tensor, on: torch.Tensor, logit_scale: torch.Tensor,
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """-log of Eq. 4's softmax mass on the patches a text feature should select.

    queries (M, D) text features (a sentence embedding or one token of an instruction), patches
    (M, N, D) the patches of each query's image, both L2-normalised; on (M, N) bool the entity's
    patches. softmax_n(scale * q . p_n) is Eq. 4's selection; the loss is -log of its mass on
    ``on``, averaged over queries (weighted by ``weight`` (M,) when given). Scalar loss."""
    if patches.shape[:2] != on.shape or queries.shape[0] != on.shape[0]:
        raise ValueError(
            f"queries {tuple(queries.shape)}, patches {tuple(patches.shape)}, on {tuple(on.shape)}"
        )
    if not on.any(1).all():
        raise ValueError("every query needs at least one target patch")
    logits = logit_scale.exp() * torch.einsum("md,mnd->mn", queries, patches)  # (M, N)
    pos = logits.masked_fill(~on, torch.finfo(logits.dtype).min)
    nll = torch.logsumexp(logits, 1) - torch.logsumexp(pos, 1)  # (M,)
    if weight is None:
        return nll.mean()
    if weight.shape != nll.shape or (weight < 0).any() or not weight.sum() > 0:
        raise ValueError(f"weight {tuple(weight.shape)} must be ({len(nll)},), >= 0, not all zero")
    return (nll * weight).sum() / weight.sum()


def patch_offset_loss(patches: torch.Tensor, head: torch.nn.Linear, offset: torch.Tensor,
                      weight: torch.Tensor) -> torch.Tensor:
    """Smooth-L1 of a linear read of each patch feature against the offset (patch units) from the
    patch's centre to the centroid of the object or container covering it.

    patches (B, N, D) L2-normalised (as Eq. 4 pools them), offset (B, N, 2), weight (B, N). Linear
    on purpose: Eq. 4 pools patches linearly, so a linearly stored offset survives the pooling and,
    added to the PE's patch position, gives the entity's centre below patch size. Scalar loss."""
    if offset.shape != (*patches.shape[:2], 2) or weight.shape != patches.shape[:2]:
        raise ValueError(f"offset {tuple(offset.shape)} / weight {tuple(weight.shape)} do not match "
                         f"patches {tuple(patches.shape)}")
    if not weight.sum() > 0:
        return patches.sum() * 0
    # Unit-norm features scaled to unit-variance components: the read's weights start at the scale of
    # the targets (a few patches) instead of having to grow ~10x at a fine-tune's learning rate.
    read = head(patches * patches.shape[-1] ** 0.5)  # (B, N, 2)
    err = torch.nn.functional.smooth_l1_loss(read, offset, beta=0.25, reduction="none").sum(-1)
    return (err * weight).sum() / weight.sum()


def attention_centre_loss(queries: torch.Tensor, patches: torch.Tensor, centre: torch.Tensor,
                          logit_scale: torch.Tensor, grid: int) -> torch.Tensor:
    """Smooth-L1 (patch units) between Eq. 4's softmax-weighted mean of the patch centres and the
    centroid of the entity a query names.

    queries (M, D), patches (M, N, D) L2-normalised, centre (M, 2) x, y in patch units (NaN rows are
    skipped). The mass term only asks for mass on the entity's patches; this asks that the mass be
    spread over the patches an entity straddles so that its first moment is the entity's centre, the
    position Eq. 4 + PE hands the policy. Scalar loss."""
    keep = ~torch.isnan(centre[:, 0])
    if not keep.any():
        return patches.sum() * 0
    n = patches.shape[1]
    if n != grid * grid:
        raise ValueError(f"{n} patches do not form the {grid} x {grid} grid")
    rows, cols = torch.div(torch.arange(n), grid, rounding_mode="floor"), torch.arange(n) % grid
    xy = torch.stack([cols, rows], 1).to(patches.dtype) + 0.5  # (N, 2)
    q, p = queries[keep], patches[keep]
    attn = (logit_scale.exp() * torch.einsum("md,mnd->mn", q, p)).softmax(-1)  # (M', N)
    err = torch.nn.functional.smooth_l1_loss(attn @ xy, centre[keep], beta=0.25, reduction="none")  # (M', 2)
    return err.sum(-1).mean()
