"""Naive closed loops, the baselines ``bench_inference`` measures the policy's step against, built
from the policy's public pieces (text and frame features, step tokens, the transformer, the head).

In increasing cost: ``"tokens"`` is the public OTTER inference (``OtterInference.__call__`` ->
``OTTER.forward_inference``): every step re-encodes and re-pools the instruction, encodes the new
frame through the image tower, turns it into a step token with that text, appends the token to a
window of step tokens and reruns the transformer over the whole window (all positions), reading the
newest; ``"features"`` keeps each frame's features and reruns extraction and pooling of all T steps
as well; ``"frames"`` keeps raw frames and re-encodes all T of them every step. All feed the policy's
``TemporalEnsembler`` rule, and with absolute time embeddings all give the policy's own actions
within float tolerance (``tests/models/test_inference.py``). With ``policy.time_embed=rope`` they
recompute a T-step window, which the policy's sliding KV cache does not (models/transformer.py): they
then serve for timing only.
"""

from __future__ import annotations

from typing import Any

import torch

from otter_exp.models.batch import as_strings, lookup
from otter_exp.models.closed_loop import push

MODES = ("tokens", "features", "frames")


class NaiveLoop:
    """A policy's closed loop done naively (see the module docstring), with the LeRobot-style calls:
    ``reset(instructions=None, done=None, text=None, text_mask=None)`` and ``select_action(obs)``."""

    def __init__(self, policy, mode: str = "features"):
        if mode not in MODES:
            raise ValueError(f"naive mode {mode!r}: use one of {', '.join(MODES)}")
        self.policy, self.mode = policy, mode
        self.batch = 0
        self.n: torch.Tensor | None = None  # (B,) valid steps in the window
        self.instructions: list[str] | None = None
        self.text: tuple[torch.Tensor, torch.Tensor] | None = None  # features given to reset()
        self.tokens: torch.Tensor | None = None  # "tokens": (B, T, W)
        self.frames: dict[str, torch.Tensor] = {}  # cam -> (B, T, ...) features or raw frames
        self.proprio: torch.Tensor | None = None  # (B, T, 10)
        self.ens = None

    @torch.inference_mode()
    def reset(self, instructions=None, done=None, text=None, text_mask=None) -> None:
        p = self.policy
        if done is not None and self.n is not None:
            done = torch.as_tensor(done).bool().to(self.n.device)
            self.n = torch.where(done, 0, self.n)
            self.ens.reset(self.batch, p.action_mean, done)
        else:
            self.n = self.tokens = self.proprio = self.ens = None
            self.frames = {}
        if instructions is not None:
            self.instructions, self.text = as_strings(instructions), None
        elif text is not None:
            mask = torch.ones(text.shape[:2], dtype=torch.bool) if text_mask is None else text_mask
            old = self.text
            if done is not None and old is not None:  # the done rows take the new episode's text
                f_l, m = old[0].clone(), old[1].clone()
                f_l[done], m[done] = text.float()[done], mask.bool()[done]
                self.text = (f_l, m)
            else:
                self.text = (text.float(), mask.bool())

    def _text(self, obs: Any) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The instruction, re-encoded (features given to reset() are taken as they are)."""
        p = self.policy
        if not p.needs_text:
            return None
        text = p.text_features(obs)
        if text is None and self.instructions is not None:
            text = p.encode_text(self.instructions)
        if text is None:
            text = self.text
        if text is None:
            raise KeyError("no instruction: pass it to reset() or put 'text'/'instruction' in obs")
        return text

    def select_action(self, obs: Any) -> torch.Tensor:
        with torch.inference_mode():
            action = self._select_action(obs)
        return action.clone()

    def _select_action(self, obs: Any) -> torch.Tensor:
        p = self.policy
        ee = lookup(obs, "proprio").float()
        b, t = ee.shape[0], p.context
        if self.n is None:
            self.batch, self.n = b, torch.zeros(b, dtype=torch.long, device=ee.device)
            self.ens = p.ensembler.bind()
            self.ens.reset(b, p.action_mean)
        if self.mode == "tokens":  # the public code, every call: text, text pooling, the new frame
            text = self._text(obs)
            frames = {c: f[:, None] for c, f in p.frame_features(obs, 1).items()}  # (B, 1, ...)
            token = p.step_tokens(frames, text, p.text_token(text), ee[:, None])[:, 0]  # (B, W)
            if self.tokens is None:
                self.tokens = token.new_zeros(b, t, token.shape[-1])
            self.tokens = push(self.tokens, token, self.n)
        else:
            frames_kept = self.mode == "frames" and not p.oracle  # the oracle has no frames to keep
            raw = {c: lookup(obs, ("pixels", c)) for c in p.cameras} if frames_kept else {}
            new = raw if raw and all(v is not None for v in raw.values()) else p.frame_features(obs, 1)
            for cam, f in new.items():
                if cam not in self.frames:
                    self.frames[cam] = f.new_zeros(b, t, *f.shape[1:])
                self.frames[cam] = push(self.frames[cam], f, self.n)
            if self.proprio is None:
                self.proprio = ee.new_zeros(b, t, ee.shape[-1])
            self.proprio = push(self.proprio, ee, self.n)
        self.n = (self.n + 1).clamp(max=t)
        need = self.ens.needs_chunk()
        if bool(need.any()):
            self.ens.add(p.chunk_targets(self._latest(obs), ee), need)
        return self.ens.act(ee)

    def _latest(self, obs: Any) -> torch.Tensor:
        """Rerun the whole window (all positions) and read the newest step; "features" and "frames"
        also re-encode the instruction and rerun extraction and pooling of every step."""
        p = self.policy
        valid = torch.arange(p.context, device=self.n.device)[None] < self.n[:, None]  # (B, T)
        if self.mode == "tokens":
            tokens = self.tokens
        else:
            text = self._text(obs)
            frames = self.frames
            if next(iter(frames.values())).dtype == torch.uint8:  # "frames": re-encode the whole window
                frames = p.encode_frames(frames, 2)
            tokens = p.step_tokens(frames, text, p.text_token(text), self.proprio)  # (B, T, W)
        h, _ = p.transformer(tokens, valid)
        return h[torch.arange(self.batch, device=h.device), self.n - 1]
