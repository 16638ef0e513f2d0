"""Closed-loop inference for ``OtterPolicy``: per-episode caches, the incremental path and the naive one.

State lives in one ``Episode`` per batch of environments. The incremental path keeps the instruction's
features and pooled token from ``reset()``, encodes each frame once, and keeps each step's token in a
left-aligned window; the transformer advances one token at a time with a KV cache until the window is
full. After that every new step slides the window, which changes every step's position (and, past the
first layer, every state), so the window is recomputed from the cached step tokens, on steps that need
a chunk only. Frames are encoded for the one output the policy reads (patches, or CLS for dfp_cls).

The naive paths, for benchmarks, in increasing cost: "tokens" is the public OTTER inference
(``OtterInference.__call__`` -> ``OTTER.forward_inference``): every step re-encodes and re-pools the
instruction, encodes the new frame through the whole image tower (as ``CLIP.encode_image`` does, the
last block's MLP and the CLS head included), turns it into a step token with that text, appends the
token to a window of step tokens and reruns the transformer over the whole window (all positions),
reading the newest; "features" keeps each frame's features and reruns extraction and pooling of all T
steps as well; "frames" keeps raw frames and re-encodes all T of them every step. All feed
``ensemble.TemporalEnsembler``, and all give the incremental path's actions within float tolerance.
"""

from __future__ import annotations

from typing import Any

import torch

from otter_exp import geometry
from otter_exp.models.batch import as_strings, lookup
from otter_exp.models.ensemble import TemporalEnsembler


class Episode:
    """Closed-loop state of a batch of environments (see the module docstring)."""

    def __init__(self, batch: int, naive: str):
        self.batch, self.naive = batch, naive  # "" incremental | "tokens" | "features" | "frames"
        self.n: torch.Tensor | None = None  # (B,) valid steps in the window
        self.text: tuple[torch.Tensor, torch.Tensor] | None = None  # (B, K, D), (B, K)
        self.text_token: torch.Tensor | None = None  # (B, tw) pooled f'_l (incremental path)
        self.text_stale: torch.Tensor | None = None  # (B,) rows whose text comes from the next obs
        self.instructions: list[str] | None = None
        self.tokens: torch.Tensor | None = None  # (B, T, W) step tokens (incremental, naive "tokens")
        self.caches: list | None = None  # per layer (k, v) (B, h, T, hd)
        self.cache_len: torch.Tensor | None = None  # (B,) cached positions valid for this window
        self.latest: torch.Tensor | None = None  # (B, W) transformer output of the newest step
        self.frames: dict[str, torch.Tensor] = {}  # naive: cam -> (B, T, ...) features or raw frames
        self.proprio: torch.Tensor | None = None  # naive: (B, T, 10)


def push(buf: torch.Tensor, value: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """Append value (B, ...) to the left-aligned window buf (B, T, ...) holding n (B,) entries;
    a full row drops its oldest entry."""
    t = buf.shape[1]
    if bool((n >= t).all()):  # the steady state: every row slides
        return torch.cat([buf[:, 1:], value[:, None].to(buf.dtype)], dim=1)
    full = (n >= t).view(-1, *([1] * (buf.dim() - 1)))
    buf = torch.where(full, torch.roll(buf, -1, dims=1), buf)
    rows = torch.arange(buf.shape[0], device=buf.device)
    buf = buf.clone()
    buf[rows, n.clamp(max=t - 1)] = value.to(buf.dtype)
    return buf


class ClosedLoop:
    """Mixin of ``OtterPolicy``'s closed-loop methods (see the policy's module docstring for the API)."""

    # ----------------------------------------------------------------- closed loop
    def episode_state(self) -> tuple[Episode | None, TemporalEnsembler]:
        """The closed-loop state (episode caches and ensembler), to be handed back to
        ``set_episode_state``: one policy can then drive several batches of environments in turn
        (e.g. two halves of the envs, one stepping its physics while the policy acts for the other)."""
        return self._episode, self.ensembler

    def set_episode_state(self, state: tuple[Episode | None, TemporalEnsembler] | None = None) -> None:
        """Restore a state from ``episode_state``, or (None) start a fresh one with no episode yet."""
        if state is None:
            e = self.ensembler
            state = (None, TemporalEnsembler(e.horizon, e.exec_horizon, e.mode, e.k))
        self._episode, self.ensembler = state

    @torch.inference_mode()
    def reset(
        self,
        instructions: list[str] | None = None,
        done: torch.Tensor | None = None,
        text: torch.Tensor | None = None,
        text_mask: torch.Tensor | None = None,
        naive: bool | str = False,
    ) -> None:
        naive = {False: "", True: "features"}.get(naive, naive)
        if naive not in ("", "tokens", "features", "frames"):
            raise ValueError(f"naive={naive!r}: use False, 'tokens', True/'features' or 'frames'")
        ep = self._episode
        if done is not None and ep is not None and ep.naive == naive:
            done = done.bool().to(self.action_mean.device)
            if done.shape != (ep.batch,):
                raise ValueError(f"done must be ({ep.batch},), got {tuple(done.shape)}")
        else:
            batch = (
                len(instructions) if instructions is not None else (None if text is None else text.shape[0])
            )
            if batch is None and done is not None:
                batch = done.shape[0]
            self._episode = ep = Episode(batch or 0, naive)
            done = None
        if ep.n is not None and done is not None:
            ep.n = torch.where(done, 0, ep.n)
            if ep.cache_len is not None:
                ep.cache_len = torch.where(done, 0, ep.cache_len)
            ep.latest = None
            self.ensembler.reset(ep.batch, self.action_mean, done)
        if not self.needs_text:
            return
        if instructions is not None:
            instructions = as_strings(instructions)
            if ep.naive:
                ep.instructions = instructions
                return
            if done is not None and ep.text is not None:  # ``instructions`` lists every row
                if len(instructions) != ep.batch:
                    raise ValueError(
                        f"reset(done=...) needs all {ep.batch} instructions, got {len(instructions)}"
                    )
                picked = [s for s, r in zip(instructions, done.tolist()) if r]
                self._set_text(self._encode_text(picked), done)
            else:
                self._set_text(self._encode_text(instructions), None)
        elif text is not None:
            mask = (
                torch.ones(text.shape[:2], dtype=torch.bool, device=text.device)
                if text_mask is None
                else text_mask
            )
            text, mask = text.float(), mask.bool()  # like instructions: one row per environment
            if done is not None and ep.text is not None:
                self._set_text((text[done], mask[done]), done)
            else:
                self._set_text((text, mask), None)
        elif ep.text is not None and done is not None:
            ep.text_stale = done if ep.text_stale is None else ep.text_stale | done

    def _set_text(self, text: tuple[torch.Tensor, torch.Tensor], rows: torch.Tensor | None) -> None:
        """Cache f_l and f'_l for all rows (rows=None) or scatter a subset's (text has rows.sum() rows)."""
        ep = self._episode
        token = self._text_token(text)
        if rows is None or ep.text is None:
            ep.text, ep.text_token = text, token
            ep.batch = ep.batch or text[0].shape[0]
        else:
            if text[0].shape[1:] != ep.text[0].shape[1:]:
                raise ValueError("text features changed shape between episodes")
            f_l, mask = ep.text[0].clone(), ep.text[1].clone()
            f_l[rows], mask[rows] = text[0], text[1]
            ep.text = (f_l, mask)
            if token is not None:
                t = ep.text_token.clone()
                t[rows] = token
                ep.text_token = t
        ep.text_stale = None if rows is None or ep.text_stale is None else ep.text_stale & ~rows

    def _episode_text(self, obs: Any) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Incremental path: cached text, filled from obs when reset() had none (or rows went stale)."""
        ep = self._episode
        if not self.needs_text:
            return None
        stale = ep.text is None or (ep.text_stale is not None and bool(ep.text_stale.any()))
        if stale:
            new = self._text(obs)
            if new is None:
                raise KeyError("no instruction: pass it to reset() or put 'text'/'instruction' in obs")
            if ep.text is None:
                self._set_text(new, None)
            else:
                rows = ep.text_stale
                self._set_text((new[0][rows], new[1][rows]), rows)
        return ep.text

    def _start_state(self, b: int, device: torch.device) -> None:
        ep = self._episode
        if ep is None:
            self._episode = ep = Episode(b, naive="")
        if ep.n is None:
            if ep.batch and ep.batch != b:
                raise ValueError(f"reset() was given {ep.batch} environments, obs has {b}")
            ep.batch = b
            ep.n = torch.zeros(b, dtype=torch.long, device=device)
            self.ensembler.reset(b, self.action_mean)
        if ep.batch != b:
            raise ValueError(f"the episode has {ep.batch} environments, obs has {b}")

    def select_action(self, obs: Any) -> torch.Tensor:
        """Runs under ``torch.inference_mode`` (no autograd bookkeeping at all; about 10% of a batch-1
        step at the embedded default); the episode state never leaves it, and the action is returned
        as an ordinary tensor, so callers may modify it in place."""
        with torch.inference_mode():
            action = self._select_action(obs)
        return action.clone()

    def _select_action(self, obs: Any) -> torch.Tensor:
        ee = lookup(obs, "proprio")
        if ee is None or ee.dim() != 2:
            raise ValueError(f"obs['proprio'] must be (B, {self.proprio_dim}) for one step")
        ee = ee.float()
        b = ee.shape[0]
        self._start_state(b, ee.device)
        need = self.ensembler.needs_chunk()  # (B,)
        if self._episode.naive:
            self._naive_observe(obs, ee)
            if bool(need.any()):
                self._add_chunk(self._naive_latest(obs), ee, need)
        else:
            self._incremental_observe(obs, ee)
            if bool(need.any()):
                self._add_chunk(self._incremental_latest(), ee, need)
        return self.ensembler.act(ee)

    act = select_action

    def _add_chunk(self, h: torch.Tensor, ee: torch.Tensor, rows: torch.Tensor) -> None:
        """h: (B, W) transformer output of the newest step -> absolute targets into the ensembler."""
        chunk = self.unnormalize_action(self.head(h).view(-1, self.horizon, self.action_dim))  # (B, H, A)
        targets = geometry.absolute_target(ee[:, None, :9].expand(-1, self.horizon, -1), chunk)
        self.ensembler.add(targets, rows)

    def _incremental_observe(self, obs: Any, ee: torch.Tensor) -> None:
        ep = self._episode
        text = self._episode_text(obs)
        frames = {c: f[:, None] for c, f in self._frames(obs, 1).items()}  # (B, 1, ...)
        token = self._tokens(frames, text, ep.text_token, ee[:, None])[:, 0]  # (B, W)
        t = self.context
        if ep.tokens is None:
            ep.tokens = token.new_zeros(ep.batch, t, token.shape[-1])
            ep.caches = self.transformer.empty_cache(ep.batch, token)
            ep.cache_len = torch.zeros_like(ep.n)
        pos = ep.n.clamp(max=t - 1)  # (B,) slot of the new token
        slid = ep.n >= t
        ep.tokens = push(ep.tokens, token, ep.n)
        ep.n = (ep.n + 1).clamp(max=t)
        ep.cache_len = torch.where(slid, -1, ep.cache_len)
        if bool((ep.cache_len == pos).all()):
            ep.latest = self.transformer.step(token, pos, ep.caches)
            ep.cache_len = pos + 1
        else:
            ep.latest = None

    def _incremental_latest(self) -> torch.Tensor:
        ep = self._episode
        if ep.latest is None:
            t = self.context
            full = bool((ep.n >= t).all())
            valid = None if full else torch.arange(t, device=ep.n.device)[None] < ep.n[:, None]  # (B, T)
            ep.latest, kv = self.transformer(ep.tokens, valid, only=ep.n - 1)  # (B, W)
            if bool((ep.n < t).all()):  # the next step can advance by the cache alone
                ep.caches = [(k.contiguous(), v.contiguous()) for k, v in kv]
                ep.cache_len = ep.n.clone()
            else:  # a full row slides at its next step, which invalidates every cached position
                ep.cache_len = torch.full_like(ep.n, -1)
        return ep.latest

    def _naive_text(self, obs: Any) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The instruction, re-encoded (naive paths; features given to reset() are taken as they are)."""
        if not self.needs_text:
            return None
        ep = self._episode
        text = self._text(obs)
        if text is None and ep.instructions is not None:
            text = self._encode_text(ep.instructions)
        if text is None:
            text = ep.text  # features given to reset(): nothing to re-encode
        if text is None:
            raise KeyError("no instruction: pass it to reset() or put 'text'/'instruction' in obs")
        return text

    def _naive_observe(self, obs: Any, ee: torch.Tensor) -> None:
        """Naive paths: "tokens" turns the new frame into a step token with freshly encoded text and
        keeps the token; "features" keeps each frame's features (encoded once), "frames" its raw
        pixels; all keep proprio in the window."""
        ep = self._episode
        t = self.context
        if ep.naive == "tokens":  # the public code, every call: text, text pooling, the new frame
            text = self._naive_text(obs)
            frames = {c: f[:, None] for c, f in self._frames(obs, 1).items()}  # (B, 1, ...)
            token = self._tokens(frames, text, self._text_token(text), ee[:, None])[:, 0]  # (B, W)
            if ep.tokens is None:
                ep.tokens = token.new_zeros(ep.batch, t, token.shape[-1])
            ep.tokens = push(ep.tokens, token, ep.n)
            ep.n = (ep.n + 1).clamp(max=t)
            return
        frames_kept = ep.naive == "frames" and not self.oracle  # the oracle has no frames to keep
        raw = {c: lookup(obs, ("pixels", c)) for c in self.cameras} if frames_kept else {}
        frames = raw if raw and all(v is not None for v in raw.values()) else self._frames(obs, 1)
        for cam, f in frames.items():
            if cam not in ep.frames:
                ep.frames[cam] = f.new_zeros(ep.batch, t, *f.shape[1:])
            ep.frames[cam] = push(ep.frames[cam], f, ep.n)
        if ep.proprio is None:
            ep.proprio = ee.new_zeros(ep.batch, t, ee.shape[-1])
        ep.proprio = push(ep.proprio, ee, ep.n)
        ep.n = (ep.n + 1).clamp(max=t)

    def _naive_latest(self, obs: Any) -> torch.Tensor:
        """Rerun the whole window (all positions) and read the newest step; "features" and "frames"
        also re-encode the instruction and rerun extraction and pooling of every step."""
        ep = self._episode
        valid = torch.arange(self.context, device=ep.n.device)[None] < ep.n[:, None]
        if ep.naive == "tokens":
            tokens = ep.tokens
        else:
            text = self._naive_text(obs)
            frames = ep.frames
            if next(iter(frames.values())).dtype == torch.uint8:  # "frames": re-encode the whole window
                frames = self._encode_frames(frames, 2)
            tokens = self._tokens(frames, text, self._text_token(text), ep.proprio)  # (B, T, W)
        h, _ = self.transformer(tokens, valid)
        return h[torch.arange(ep.batch, device=h.device), ep.n - 1]
