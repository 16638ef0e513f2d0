"""Training windows: T context steps ending at a uniformly drawn frame, each with an H-step action chunk.

This plays the part of TorchRL's ``SliceSampler`` for our layout (episodes stored back to back, known
starts and lengths) with two things it does not give us directly: padding at both episode ends with
explicit masks, and a sampler whose whole state is one ``torch.Generator`` (so a resumed run draws the
same windows as an uninterrupted one). Every frame of the dataset is equally likely to end a window;
context steps before the episode's first frame repeat that frame and are masked out (``step_mask``),
chunk targets past the episode's last frame repeat it and, with ``past_end="mask"``, are masked out
(``chunk_mask``); with ``past_end="pad"`` they are supervised: "stay at the last target". Why both:
masking never teaches what to do once the episode's last pose is reached (measured: a privileged-state
policy then hovers with the object in hand, 1/20 placed), padding teaches it to stay (20/20).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from otter_exp.geometry import delta_action


@dataclass
class Windows:
    frames: torch.Tensor  # (B, T) long: dataset row of each context step (clamped into the episode)
    step_mask: torch.Tensor  # (B, T) bool: False for context steps before the episode start
    chunk_frames: torch.Tensor  # (B, T, H) long: dataset row of each chunk target (clamped)
    chunk_mask: torch.Tensor  # (B, T, H) bool: False past the episode end
    episode: torch.Tensor  # (B,) long: position of the episode in the episode table


class WindowSampler:
    """Draws windows from episodes given by their first dataset row and length."""

    PAST_END = ("pad", "mask")

    def __init__(self, starts, lengths, context: int, horizon: int, past_end: str = "mask"):
        self.starts = torch.tensor(list(starts), dtype=torch.long)  # (E,)
        self.lengths = torch.tensor(list(lengths), dtype=torch.long)  # (E,)
        if self.starts.shape != self.lengths.shape or self.starts.dim() != 1 or len(self.starts) == 0:
            raise ValueError("WindowSampler needs equal-length, non-empty 1-D starts and lengths")
        if (self.lengths < 1).any():
            raise ValueError("WindowSampler: every episode needs at least one step")
        if context < 1 or horizon < 1:
            raise ValueError(f"WindowSampler: context={context} and horizon={horizon} must be >= 1")
        if past_end not in self.PAST_END:
            raise ValueError(f"past_end={past_end!r} (train.chunk_pad): use {' or '.join(self.PAST_END)}")
        self.context, self.horizon, self.past_end = context, horizon, past_end
        # Cumulative lengths map a uniform draw over all frames to (episode, step).
        self._cum = torch.cumsum(self.lengths, 0)  # (E,)
        self.num_frames = int(self._cum[-1])

    def sample(self, batch_size: int, gen: torch.Generator) -> Windows:
        flat = torch.randint(0, self.num_frames, (batch_size,), generator=gen)  # (B,)
        return self.windows_at(flat)

    def windows_at(self, flat: torch.Tensor) -> Windows:
        """Windows ending at the given positions in the concatenation of all episodes (B,)."""
        ep = torch.searchsorted(self._cum, flat, right=True)  # (B,)
        step = flat - (self._cum[ep] - self.lengths[ep])  # (B,) step of the window's last frame
        start, length = self.starts[ep], self.lengths[ep]
        offs = torch.arange(self.context) - (self.context - 1)  # (T,) = -(T-1) .. 0
        ctx = step[:, None] + offs[None, :]  # (B, T) episode-local step of each context frame
        step_mask = ctx >= 0
        ctx = ctx.clamp(min=0)
        ahead = ctx[:, :, None] + torch.arange(self.horizon)[None, None, :]  # (B, T, H)
        chunk_mask = ahead < length[:, None, None]  # (B, T, H)
        if self.past_end == "pad":
            chunk_mask = torch.ones_like(chunk_mask)
        ahead = torch.minimum(ahead, length[:, None, None] - 1)
        return Windows(
            frames=start[:, None] + ctx,
            step_mask=step_mask,
            chunk_frames=start[:, None, None] + ahead,
            chunk_mask=chunk_mask,
            episode=ep,
        )


def action_chunks(proprio: torch.Tensor, target: torch.Tensor, w: Windows) -> torch.Tensor:
    """Chunk targets relative to the pose at each context step: delta_action(proprio_t, target_{t+i}).

    proprio, target: (N, 10) for the whole dataset. Returns (B, T, H, 10).
    """
    p = proprio[w.frames]  # (B, T, 10)
    tgt = target[w.chunk_frames]  # (B, T, H, 10)
    return delta_action(p[:, :, None, :].expand_as(tgt), tgt).to(torch.float32)
