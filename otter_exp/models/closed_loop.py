"""Closed-loop inference for ``OtterPolicy``: an explicit per-environment state and one step function.

The model holds no episode state. ``init_state`` makes a ``TensorDict`` (batch = environments) and
``step(obs, state) -> (action, state)`` advances it by one observation; several batches of
environments (evaluation groups in their own threads, a TorchRL rollout) each keep their own state,
with no lock and no swapping. The LeRobot-style ``reset`` / ``select_action`` is a thin wrapper that
keeps one state on the module; ``actor.ClosedLoopActor`` is the ``TensorDictModule`` form.

State keys (B environments; T = context, W = step-token width, L layers, h heads, hd head width):

    "step"        int64 (B,)            steps taken in this episode
    "text", "text_mask"  (B, K, D) float32, (B, K) bool  the instruction's token features f_l
    "text_token"  (B, tw)               its pooled token f'_l (use_fl)
    "text_stale"  bool (B,)             rows whose text comes from the next observation
    "keys", "values"  (B, L, h, T, hd)  every layer's KV cache (the transformer's dtype)
    "tokens"      (B, T, W)             absolute time only: the left-aligned window of step tokens
    "cache_len"   int64 (B,)            absolute time only: cached positions valid for this window
    "ens_targets", "ens_age", "ens_valid"  the ``TemporalEnsembler``'s store (its ``buffers()``)

Each step encodes the new frame once (only the output the policy reads), turns it into a step token
with the episode's cached text, and advances the causal transformer by that one token with the KV
cache. With ``policy.time_embed=rope`` that is all, at every step (cached keys carry their absolute
step and the cache is a ring buffer of T slots). With absolute time embeddings a full window's
slide changes every step's position: the window is then recomputed from the cached step tokens (the
encoder, extraction and pooling never rerun), on steps that need a chunk only.

``step`` updates the state it is given in place (its tensors, as a TorchRL module writes into its
tensordict) and returns it, as ``reset_state`` does. Keep a ``state.clone()`` to go back to one.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict

from otter_exp import geometry
from otter_exp.models.batch import as_strings, lookup
from otter_exp.models.ensemble import TemporalEnsembler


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


ENSEMBLE_KEYS = {k: f"ens_{k}" for k in TemporalEnsembler.BUFFERS}  # the ensembler's store in the state


def _store(state: TensorDict, ens: TemporalEnsembler) -> None:
    for k, v in ens.buffers().items():
        state.set(ENSEMBLE_KEYS[k], v)


def _bind(policy, state: TensorDict) -> TemporalEnsembler:
    """The policy's ensembling rule over this state's store."""
    return policy.ensembler.bind({k: state[key] for k, key in ENSEMBLE_KEYS.items()})


def _caches(state) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The state's KV cache as per-layer (k, v) views (B, h, T, hd): writes go into the state."""
    keys, values = state["keys"], state["values"]
    return [(keys[:, i], values[:, i]) for i in range(keys.shape[1])]


class ClosedLoop:
    """Mixin of ``OtterPolicy``'s closed-loop methods (see the module docstring)."""

    # ----------------------------------------------------------------- explicit state
    def init_state(
        self,
        instructions: list[str] | None = None,
        text: torch.Tensor | None = None,
        text_mask: torch.Tensor | None = None,
        batch: int | None = None,
    ) -> TensorDict:
        """A fresh closed-loop state for B environments: B from ``instructions`` (encoded here, once per
        episode), ``text`` features (B, K, D) with optional ``text_mask`` (B, K), or ``batch`` (the
        text then comes from the first observation's "text"/"instruction")."""
        with torch.inference_mode():
            text_pair = self._given_text(instructions, text, text_mask)
            b = text_pair[0].shape[0] if text_pair is not None else batch
            b = len(instructions) if b is None and instructions is not None else b
            if b is None:
                raise ValueError("init_state needs instructions, text features or batch")
            if batch is not None and batch != b:
                raise ValueError(f"init_state(batch={batch}) but the text has {b} rows")
            dev, tf = self.action_mean.device, self.transformer
            shape, dtype = tf.cache_shape(b), tf.cache_dtype(self.action_mean)
            state = TensorDict(
                {
                    "step": torch.zeros(b, dtype=torch.long, device=dev),
                    "text_stale": torch.zeros(b, dtype=torch.bool, device=dev),
                    "keys": torch.zeros(shape, dtype=dtype, device=dev),
                    "values": torch.zeros(shape, dtype=dtype, device=dev),
                },
                batch_size=[b],
                device=dev,
            )
            if not tf.rope:
                state["tokens"] = torch.zeros(b, self.context, self.token_width, device=dev)
                state["cache_len"] = torch.zeros(b, dtype=torch.long, device=dev)
            ens = self.ensembler.bind()
            ens.reset(b, self.action_mean)
            _store(state, ens)
            if self.needs_text and text_pair is not None:
                self._set_text(state, text_pair, None)
        return state

    def reset_state(
        self,
        state: TensorDict,
        done: torch.Tensor,
        instructions: list[str] | None = None,
        text: torch.Tensor | None = None,
        text_mask: torch.Tensor | None = None,
    ) -> TensorDict:
        """Start new episodes in the rows where ``done`` (B,) is True. ``instructions`` / ``text`` list
        every row (only the done rows are read); without either, those rows take their text from the
        next observation."""
        b = state.batch_size[0]
        done = torch.as_tensor(done).bool().to(self.action_mean.device)
        if done.shape != (b,):
            raise ValueError(f"done must be ({b},), got {tuple(done.shape)}")
        with torch.inference_mode():
            state["step"] = torch.where(done, 0, state["step"])
            if "cache_len" in state.keys():
                state["cache_len"] = torch.where(done, 0, state["cache_len"])
            ens = _bind(self, state)
            ens.reset(b, self.action_mean, done)
            _store(state, ens)
            if not self.needs_text:
                return state
            if instructions is not None:
                instructions = as_strings(instructions)
                if len(instructions) != b:
                    raise ValueError(f"reset with done needs all {b} instructions, got {len(instructions)}")
                picked = [s for s, r in zip(instructions, done.tolist()) if r]
                new = self.encode_text(picked) if picked else None
            elif text is not None:
                t, m = self._given_text(None, text, text_mask)
                new = (t[done], m[done])
            else:
                state["text_stale"] = state["text_stale"] | done
                return state
            if new is not None:
                self._set_text(state, new, done if "text" in state.keys() else None)
        return state

    def _given_text(self, instructions, text, text_mask) -> tuple[torch.Tensor, torch.Tensor] | None:
        """(f_l (B, K, D) float32, mask (B, K) bool) from instruction strings or features, or None."""
        if instructions is not None:
            return self.encode_text(as_strings(instructions)) if self.needs_text else None
        if text is None:
            return None
        if text_mask is None:
            text_mask = torch.ones(text.shape[:2], dtype=torch.bool, device=text.device)
        return text.float(), text_mask.bool()

    def _set_text(self, state: TensorDict, text: tuple[torch.Tensor, torch.Tensor], rows) -> None:
        """Cache f_l and f'_l for all rows (rows=None) or scatter a subset's (text has rows.sum() rows)."""
        token = self.text_token(text)
        new = {"text": text[0], "text_mask": text[1]} | ({"text_token": token} if token is not None else {})
        if rows is None:
            if text[0].shape[0] != state.batch_size[0]:
                b, got = state.batch_size[0], text[0].shape[0]
                raise ValueError(f"the state has {b} environments, the text {got}")
            state.update(new)
            state["text_stale"] = torch.zeros_like(state["text_stale"])
            return
        if text[0].shape[1:] != state["text"].shape[1:]:
            raise ValueError("text features changed shape between episodes")
        for key, val in new.items():
            full = state[key].clone()
            full[rows] = val.to(full.dtype)
            state[key] = full
        state["text_stale"] = state["text_stale"] & ~rows

    def _state_text(self, obs: Any, state: TensorDict) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The episode's cached text, filled from obs where the state has none (or rows went stale)."""
        if not self.needs_text:
            return None
        missing = "text" not in state.keys()
        if missing or bool(state["text_stale"].any()):
            new = self.text_features(obs)
            if new is None:
                raise KeyError("no instruction: give it to init_state/reset, or 'text'/'instruction' in obs")
            rows = None if missing else state["text_stale"]
            self._set_text(state, new if missing else (new[0][rows], new[1][rows]), rows)
        return state["text"], state["text_mask"]

    # ----------------------------------------------------------------- the step
    def step(self, obs: Any, state: TensorDict) -> tuple[torch.Tensor, TensorDict]:
        """obs holds one step: per camera ``("pixels", cam)`` (B, H, W, 3) uint8 or ``("patches", cam)``
        (B, N, D) / ``("cls", cam)`` (B, D) features, ``"proprio"`` (B, 10) (oracle_state: ``"state"``
        (B, S)) -> the (B, 10) delta action and the next state. Runs under ``torch.inference_mode``
        (no autograd bookkeeping at all; about 10% of a batch-1 step at the embedded default); the
        action comes back as an ordinary tensor, so callers may modify it in place."""
        with torch.inference_mode():
            action, state = self._step(obs, state)
        return action.clone(), state

    def _step(self, obs: Any, state: TensorDict) -> tuple[torch.Tensor, TensorDict]:
        ee = lookup(obs, "proprio")
        if ee is None or ee.dim() != 2:
            raise ValueError(f"obs['proprio'] must be (B, {self.proprio_dim}) for one step")
        ee = ee.float()
        b = ee.shape[0]
        if state.batch_size[0] != b:
            raise ValueError(f"the state has {state.batch_size[0]} environments, obs has {b}")
        text = self._state_text(obs, state)
        # Why a dict and in-place writes: one items() call and copy_ into the state's own tensors cost
        # ~10 us a step, where TensorDict get/set per entry cost ~100 us (1% of a batch-1 step).
        s = dict(state.items())
        frames = {c: f[:, None] for c, f in self.frame_features(obs, 1).items()}  # (B, 1, ...)
        text_token = s.get("text_token") if self.use_fl else None
        token = self.step_tokens(frames, text, text_token, ee[:, None])[:, 0]  # (B, W)
        ens = self.ensembler.bind({k: s[key] for k, key in ENSEMBLE_KEYS.items()})
        need = ens.needs_chunk()  # (B,)
        needed = bool(need.any())
        if self.transformer.rope:  # one token, whatever the step: the cache is a ring buffer
            latest = self.transformer.step(token, s["step"], _caches(s))
        else:
            latest = self._absolute_advance(token, s, needed)
        if needed:
            ens.add(self.chunk_targets(latest, ee), need)
        action = ens.act(ee)
        s["step"].add_(1)
        for k, key in ENSEMBLE_KEYS.items():
            s[key].copy_(getattr(ens, k))
        return action, state

    def chunk_targets(self, h: torch.Tensor, ee: torch.Tensor) -> torch.Tensor:
        """h: (B, W) transformer output of the newest step, ee (B, 10) its pose -> the chunk's absolute
        targets (B, H, 10), as the ensembler takes them."""
        chunk = self.unnormalize_action(self.head(h).view(-1, self.horizon, self.action_dim))  # (B, H, A)
        return geometry.absolute_target(ee[:, None, :9].expand(-1, self.horizon, -1), chunk)

    def _absolute_advance(self, token: torch.Tensor, s: dict, needed: bool) -> torch.Tensor | None:
        """Absolute time: push the token into the window and advance by the cache while no row has slid;
        otherwise recompute the window (only when a chunk is ``needed``). s: the state's entries,
        written in place. -> (B, W) newest output (None: not needed and not computed)."""
        t = self.context
        n = s["step"].clamp(max=t)  # (B,) valid steps in the window before this one
        pos = n.clamp(max=t - 1)  # (B,) slot of the new token
        tokens = s["tokens"]
        tokens.copy_(push(tokens, token, n))
        cache_len = s["cache_len"]
        cache_len.masked_fill_(n >= t, -1)  # a row that slides loses its cache
        n = (n + 1).clamp(max=t)
        if bool((cache_len == pos).all()):
            cache_len.copy_(pos + 1)
            return self.transformer.step(token, pos, _caches(s))
        if not needed:
            return None
        full = bool((n >= t).all())
        valid = None if full else torch.arange(t, device=n.device)[None] < n[:, None]  # (B, T)
        latest, kv = self.transformer(tokens, valid, only=n - 1)  # (B, W)
        if bool((n < t).all()):  # the next step can advance by the cache alone
            for i, (k, v) in enumerate(kv):
                s["keys"][:, i].copy_(k)
                s["values"][:, i].copy_(v)
            cache_len.copy_(n)
        else:  # a full row slides at its next step, which invalidates every cached position
            cache_len.fill_(-1)
        return latest

    # ----------------------------------------------------------------- LeRobot-style wrapper
    def reset(
        self,
        instructions: list[str] | None = None,
        done: torch.Tensor | None = None,
        text: torch.Tensor | None = None,
        text_mask: torch.Tensor | None = None,
    ) -> None:
        """Start episodes for all rows, or (``done`` (B,) bool) only for those rows, in the state this
        module keeps for ``select_action`` (see ``init_state`` / ``reset_state``)."""
        state = getattr(self, "_state", None)
        if done is not None and state is not None and state.batch_size[0] == len(done):
            self._state = self.reset_state(state, done, instructions, text, text_mask)
        elif instructions is None and text is None:
            self._state = None if done is None else self.init_state(batch=len(done))  # batch from obs
        else:
            self._state = self.init_state(instructions, text, text_mask)

    def select_action(self, obs: Any) -> torch.Tensor:
        """One step of the module's own state (``step``); a fresh state at the first call."""
        if getattr(self, "_state", None) is None:
            self._state = self.init_state(batch=lookup(obs, "proprio").shape[0])
        action, self._state = self.step(obs, self._state)
        return action

    act = select_action
