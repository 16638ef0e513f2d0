"""The OTTER policy: text-aware extraction -> per-camera pooling -> causal transformer -> action chunks.

Every ablation of the paper is a switch of this one model (``AblationConfig``):
``fusion`` otter (Eq. 4) | dfp (vision and text pooled separately, f_v + PE straight into the camera
pooler) | dfp_cls (CLIP's CLS token, a one-token set, into the camera pooler) | xattn (learned
cross-attention f_l -> f_v + PE in place of Eq. 4); ``use_fe`` / ``use_fl`` drop the proprio token f_e /
the pooled text token f'_l; ``vision=scratch_vit`` and ``finetune_encoder`` make the encoder trainable.
The step token is the concatenation [camera tokens in ``cameras`` order, f'_l, f_e], so its width
(704 in the paper: 2 x 256 + 128 + 64) follows from which parts are present.
``step_input="oracle_state"`` replaces the camera tokens by an MLP embedding of the env's privileged
state (``"state"`` (B, T, S), normalised by its stats) of the same width, and keeps f'_l and f_e, the
transformer and the head: the oracle row, an upper bound that separates perception from control.

API (LeRobot style)
-------------------
``OtterPolicy(policy_cfg, ablation_cfg, feature_dim, cameras, grid=(h, w), encoder=None,
proprio_dim=10, action_dim=10, state_dim=0)`` (oracle_state needs ``state_dim`` > 0). ``encoder`` (an
``encoders.Encoder``) is needed only to turn raw pixels or instruction strings into features; it is
required when it is trainable.

``forward(batch) -> (loss, info)``, batch a dict or TensorDict (nested keys as tuples) with
- per camera, EITHER cached features ``("patches", cam)`` (B, T, N, D) float/fp16 (``("cls", cam)``
  (B, T, D) for dfp_cls) OR ``("pixels", cam)`` uint8 (B, T, H, W, 3), required when the encoder is
  trainable (finetune_clip, no_clip_vision);
- ``"text"`` (B, K, D) with optional ``"text_mask"`` (B, K) bool (True = real token), OR
  ``"instruction"`` (B strings), encoded by the policy's encoder;
- oracle_state instead of any camera input: ``"state"`` (B, T, S) float;
- ``"proprio"`` (B, T, 10) raw ee pose; ``"action_chunk"`` (B, T, H, 10) raw delta targets;
- optional ``"chunk_mask"`` (B, T, H) bool (False: target past the episode's end) and ``"step_mask"``
  (B, T) bool (False: padded context step; padding may sit on either side, positions count valid
  steps only). loss = L1 in normalised action space (gripper included) over valid entries; info holds
  0-d detached tensors: loss, l1_pos, l1_rot, l1_grip and tau/<cam> (otter fusion).
Normalisation: ``set_stats({"action": {"mean", "std"}, "proprio": {"mean", "std"}})`` (each (10,),
array-like; oracle_state also needs ``"state"``, each (S,)) fills buffers that are saved with the
checkpoint; std is clamped to >= 1e-3.

``predict_action_chunk(obs) -> (B, H, 10)``: stateless; obs has the forward keys (targets not needed)
with a time axis (B, T', ...) or without one (a single step); returns the un-normalised deltas, relative
to the ee pose of the latest valid step, that the model predicts at that step.

Closed loop (``closed_loop.py``; batched over environments; call ``eval()`` first). The model keeps
no episode state:
- ``init_state(instructions=None, text=None, text_mask=None, batch=None) -> TensorDict`` (batch =
  environments: cached text features, KV cache, step counter, ensembler store); the instruction is
  encoded here, once per episode (or comes from the first observation's "text"/"instruction");
  ``reset_state(state, done, ...)`` restarts the rows where ``done`` (B,) is True.
- ``step(obs, state) -> (action (B, 10), state)``: obs holds one step: per camera ``("pixels", cam)``
  (B, H, W, 3) uint8 or ``("patches", cam)`` (B, N, D) / ``("cls", cam)`` (B, D), and ``"proprio"``
  (B, 10). Each frame is encoded once and the transformer advances by one token with a KV cache
  (``policy.time_embed``: with rope always; with absolute embeddings the window is recomputed from
  cached step tokens once it slides). Chunks are blended by ``ensemble.TemporalEnsembler``
  (exec_horizon, ensemble mode and k from the policy config). ``actor.ClosedLoopActor`` is the
  ``TensorDictModule`` form (TorchRL's ``env.rollout`` and collectors).
- LeRobot style, a thin wrapper keeping one state on the module: ``reset(instructions=None, done=None,
  text=None, text_mask=None)`` (all rows, or only the ``done`` rows: ``instructions`` / ``text`` then
  still list every row) and ``select_action(obs) -> (B, 10)`` (``act`` is the same).

Checkpoints: ``checkpoint_state()`` -> {"format", "arch" (JSON), "encoder" (JSON: name, weights_id),
"weights" {name: tensor}} holds trainable weights and the normalisation buffers only, never a frozen
encoder's weights, in plain tensors and strings (``runtime.checkpoint`` writes it as safetensors and
JSON). ``load_checkpoint_state(state)`` refuses another architecture or encoder with a
message naming what differs.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from otter_exp.models.batch import as_strings, lookup
from otter_exp.models.closed_loop import ClosedLoop
from otter_exp.models.ensemble import TemporalEnsembler
from otter_exp.models.extraction import CrossAttentionFusion, TextAwareExtraction, sincos_pos_embed
from otter_exp.models.policy_records import PolicyRecords
from otter_exp.models.pooling import AttentionPooling
from otter_exp.models.transformer import CausalTransformer

FUSIONS = ("otter", "dfp", "dfp_cls", "xattn")


class OtterPolicy(ClosedLoop, PolicyRecords, nn.Module):
    def __init__(
        self,
        policy_cfg: Any,
        ablation_cfg: Any,
        feature_dim: int,
        cameras: list[str],
        grid: tuple[int, int] = (16, 16),
        encoder: nn.Module | None = None,
        proprio_dim: int = 10,
        action_dim: int = 10,
        state_dim: int = 0,
    ):
        super().__init__()
        p, a = policy_cfg, ablation_cfg
        self.oracle = getattr(a, "step_input", "vision") == "oracle_state"
        if self.oracle and state_dim < 1:
            raise ValueError("ablation.step_input=oracle_state needs state_dim >= 1 (the env's state width)")
        if a.fusion not in FUSIONS:
            raise ValueError(f"ablation.fusion={a.fusion!r}: use one of {', '.join(FUSIONS)}")
        cameras = list(cameras)
        if not cameras or len(set(cameras)) != len(cameras):
            raise ValueError(f"cameras must be distinct and at least one, got {cameras}")
        for cam in cameras:
            if not cam.isidentifier():
                raise ValueError(f"camera name {cam!r} must be a Python identifier")
        needs_trainable = a.vision == "scratch_vit" or a.finetune_encoder
        if needs_trainable and (encoder is None or not encoder.trainable):
            raise ValueError(
                f"ablation {a.name!r} trains the encoder: pass a trainable encoder "
                "(build_encoder(enc_cfg, ablation_cfg))"
            )
        if encoder is not None:
            if encoder.feature_dim != feature_dim or tuple(encoder.grid) != tuple(grid):
                raise ValueError(
                    f"encoder gives {encoder.feature_dim}-d features on a {tuple(encoder.grid)} grid, "
                    f"the policy was built for {feature_dim}-d on {tuple(grid)}"
                )
        self.policy_cfg, self.ablation_cfg = p, a
        self.fusion, self.use_fl, self.use_fe = a.fusion, bool(a.use_fl), bool(a.use_fe)
        self.cameras, self.grid, self.feature_dim = cameras, tuple(grid), feature_dim
        self.horizon, self.context, self.action_dim = p.horizon, p.context, action_dim
        self.proprio_dim = proprio_dim
        self.state_dim = int(state_dim) if self.oracle else 0
        self.encoder = encoder
        d = feature_dim

        def pooler(width: int) -> AttentionPooling:
            return AttentionPooling(
                d, width, p.pool_readouts, p.pool_heads, p.pool_blocks, p.pool_mlp, p.dropout
            )

        pe_args = (p.pos_embed, p.pos_base, p.pos_scale)  # Eq. 4's PE (and DFP's)
        if self.oracle:  # no images: neither extraction nor camera pooling
            self.extract = None
        elif self.fusion == "otter":
            self.extract = nn.ModuleDict(
                {c: TextAwareExtraction(d, self.grid, p.tau_init, *pe_args) for c in cameras}
            )
        elif self.fusion == "xattn":
            self.extract = nn.ModuleDict(
                {c: CrossAttentionFusion(d, self.grid, p.pool_heads, *pe_args) for c in cameras}
            )
        else:
            self.extract = None
        if self.fusion == "dfp" and not self.oracle:
            self.register_buffer("patch_pos", sincos_pos_embed(d, self.grid, *pe_args), persistent=False)
        pools = {} if self.oracle else {c: pooler(p.vision_pool_width) for c in cameras}
        self.vision_pool = nn.ModuleDict(pools)
        self.state_embed = None
        if self.oracle:  # as wide as the camera tokens it stands in for
            state_width = len(cameras) * p.pool_readouts * p.vision_pool_width
            self.state_embed = nn.Sequential(
                nn.Linear(self.state_dim, p.pool_mlp), nn.GELU(), nn.Linear(p.pool_mlp, state_width)
            )
            self.register_buffer("state_mean", torch.zeros(self.state_dim))
            self.register_buffer("state_std", torch.ones(self.state_dim))
        self.text_pool = pooler(p.text_pool_width) if self.use_fl else None
        self.proprio_embed = nn.Linear(proprio_dim, p.proprio_width) if self.use_fe else None
        width = sum(m.out_dim for m in self.vision_pool.values())
        width += self.state_embed[-1].out_features if self.oracle else 0
        width += self.text_pool.out_dim if self.use_fl else 0
        width += p.proprio_width if self.use_fe else 0
        self.token_width = width
        self.transformer = CausalTransformer(
            width, p.n_layers, p.n_heads, p.mlp_dim, p.context, p.dropout, str(p.time_embed)
        )
        self.head = nn.Linear(width, p.horizon * action_dim)
        self.register_buffer("action_mean", torch.zeros(action_dim))
        self.register_buffer("action_std", torch.ones(action_dim))
        self.register_buffer("proprio_mean", torch.zeros(proprio_dim))
        self.register_buffer("proprio_std", torch.ones(proprio_dim))
        self.ensembler = TemporalEnsembler(p.horizon, p.exec_horizon, p.ensemble, p.ensemble_k)
        self._state = None  # the LeRobot-style wrapper's closed-loop state (closed_loop.py)
        self.inference_dtype = torch.float32  # see set_inference_dtype

    # ----------------------------------------------------------------- bookkeeping
    @property
    def needs_text(self) -> bool:
        return self.use_fl or (self.fusion in ("otter", "xattn") and not self.oracle)

    @property
    def frame_key(self) -> str:
        return "cls" if self.fusion == "dfp_cls" else "patches"

    def set_stats(self, stats: Mapping[str, Mapping[str, Any]]) -> None:
        for name in ("action", "proprio") + (("state",) if self.oracle else ()):
            if name not in stats or "mean" not in stats[name] or "std" not in stats[name]:
                raise KeyError(f"stats must hold {name!r} with 'mean' and 'std' (LeRobot layout)")
            mean = torch.as_tensor(stats[name]["mean"], dtype=torch.float32).flatten()
            std = torch.as_tensor(stats[name]["std"], dtype=torch.float32).flatten()
            buf_mean, buf_std = getattr(self, f"{name}_mean"), getattr(self, f"{name}_std")
            if mean.shape != buf_mean.shape or std.shape != buf_std.shape:
                raise ValueError(f"{name} stats must be {tuple(buf_mean.shape)}, got {tuple(mean.shape)}")
            buf_mean.copy_(mean)
            buf_std.copy_(std.clamp_min(1e-3))

    def set_inference_dtype(self, dtype: torch.dtype | str) -> OtterPolicy:
        """Run the two heavy parts, the encoder and the causal transformer, in ``dtype`` (bfloat16 or
        float32 again) for inference; everything else (extraction, pooling, the head, the ensembler's
        absolute poses in metres) stays float32, and their outputs come back as float32.

        Why: on a CPU with AVX512-BF16 (and on GPUs) bf16 matrix products run faster (1.3-1.8x for
        the step's GEMMs here, 1.07-1.28x for the whole step) and move half the bytes; actions then
        differ from float32 by bf16 rounding (<= 0.5 mm in position on a trained run,
        docs/performance.md; ``tests/models/test_precision.py`` bounds it). The cast is in place and
        for inference only: ``forward`` (the training loss) refuses a policy not in float32."""
        dtype = {"bf16": torch.bfloat16, "fp32": torch.float32}.get(dtype, dtype)
        if dtype not in (torch.bfloat16, torch.float32):
            raise ValueError(f"inference dtype {dtype!r}: use torch.bfloat16 ('bf16') or torch.float32")
        self.transformer.to(dtype)
        if self.encoder is not None:  # its towers; the pixel normalisation buffers stay float32
            for tower in self.encoder.children():
                tower.to(dtype)
        self.inference_dtype = dtype
        return self

    def set_execution(self, exec_horizon: int | None = None, ensemble: str | None = None,
                      k: float | None = None) -> OtterPolicy:
        """Execute chunks with other settings than the policy config's (None keeps each): the
        receding horizon E, the ensembling mode and its weight k. Why: they act only at inference
        (training predicts whole H-step chunks), so an evaluation may sweep them on the same weights
        (``eval.exec_horizon`` / ``eval.ensemble`` / ``eval.ensemble_k``). Call before ``reset``."""
        old = self.ensembler
        self.ensembler = TemporalEnsembler(
            old.horizon, old.exec_horizon if exec_horizon is None else int(exec_horizon),
            old.mode if ensemble is None else str(ensemble), old.k if k is None else float(k))
        return self

    # ----------------------------------------------------------------- features
    def _grad_ctx(self, part: str):
        trainable = self.encoder is not None and getattr(self.encoder, f"{part}_trainable")
        return torch.enable_grad() if trainable and torch.is_grad_enabled() else torch.no_grad()

    def encode_text(self, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        if self.encoder is None:
            raise ValueError("instruction strings need an encoder; pass text features as 'text' instead")
        with self._grad_ctx("text"):
            f_l, mask = self.encoder.encode_text(instructions)
        return f_l.float(), mask

    def text_features(self, batch: Any) -> tuple[torch.Tensor, torch.Tensor] | None:
        """-> (f_l (B, K, D), mask (B, K)) from "text" features or "instruction" strings; None if absent."""
        text = lookup(batch, "text")
        if text is not None:
            mask = lookup(batch, "text_mask")
            if mask is None:
                mask = torch.ones(text.shape[:2], dtype=torch.bool, device=text.device)
            return text.float(), mask.bool()
        instr = lookup(batch, "instruction")
        if instr is not None:
            return self.encode_text(as_strings(instr))
        return None

    def frame_features(self, batch: Any, lead: int) -> dict[str, torch.Tensor]:
        """cam -> features (*lead, N, D) or (*lead, D) for dfp_cls; ``lead`` leading axes (1 or 2).
        Cached features are used as given; raw frames of all cameras go through the encoder in one call.
        oracle_state: {"state": (*lead, S)} instead."""
        if self.oracle:
            state = lookup(batch, "state")
            if state is None or state.dim() != lead + 1 or state.shape[-1] != self.state_dim:
                got = None if state is None else tuple(state.shape)
                raise ValueError(f"oracle_state: the batch must carry 'state' (*lead, {self.state_dim}) with "
                                 f"{lead} leading axes, got {got}")
            return {"state": state.float()}
        out, raw = {}, {}
        trainable = self.encoder is not None and self.encoder.vision_trainable
        for cam in self.cameras:
            feat = None if trainable else lookup(batch, (self.frame_key, cam))
            if feat is not None:
                out[cam] = feat.float()
                continue
            pix = lookup(batch, ("pixels", cam))
            if pix is None:
                need = (
                    "raw ('pixels', cam) (the encoder is trainable)"
                    if trainable
                    else f"('{self.frame_key}', cam) features or ('pixels', cam) images"
                )
                raise KeyError(f"camera {cam!r}: the batch must carry {need}")
            raw[cam] = pix
        if raw:
            out.update(self.encode_frames(raw, lead))
        return {cam: out[cam] for cam in self.cameras}

    def encode_frames(self, raw: dict[str, torch.Tensor], lead: int) -> dict[str, torch.Tensor]:
        """cam -> pixels (*lead, H, W, 3) -> cam -> features; same-sized cameras share one encoder call."""
        if self.encoder is None:
            raise ValueError(f"cameras {sorted(raw)}: raw pixels need an encoder")
        out = {}
        by_shape: dict[tuple, list[str]] = {}
        for cam, pix in raw.items():
            by_shape.setdefault((tuple(pix.shape), pix.dtype), []).append(cam)
        for (shape, _), cams in by_shape.items():
            flat = torch.cat([raw[c].flatten(0, lead - 1) for c in cams])  # (C * prod(lead), H, W, 3)
            with self._grad_ctx("vision"):  # only the output the policy reads (less work, same values)
                feat = self.encoder.encode_image(flat, keys=(self.frame_key,))[self.frame_key]
            for cam, f in zip(cams, feat.chunk(len(cams))):
                out[cam] = f.reshape(*shape[:lead], *f.shape[1:]).float()
        return out

    def text_token(self, text: tuple[torch.Tensor, torch.Tensor] | None) -> torch.Tensor | None:
        if not self.use_fl:
            return None
        return self.text_pool(*text)  # (B, tw)

    def step_tokens(
        self,
        frames: dict[str, torch.Tensor],
        text: tuple[torch.Tensor, torch.Tensor] | None,
        text_token: torch.Tensor | None,
        proprio: torch.Tensor,
    ) -> torch.Tensor:
        """frames: cam -> (B, T, N, D) or (B, T, D) (oracle: "state" -> (B, T, S)); text: (B, K, D),
        (B, K); text_token: (B, tw); proprio: (B, T, 10) raw -> step tokens (B, T, W)."""
        b, t = proprio.shape[:2]
        parts = []
        if self.oracle:
            parts.append(self.state_embed((frames["state"] - self.state_mean) / self.state_std))  # (B, T, sw)
        f_l = mask = None  # dfp, dfp_cls: the camera tokens read no text
        if self.extract is not None:
            f_l, mask = text
            k = f_l.shape[1]
            f_l = f_l[:, None].expand(b, t, *f_l.shape[1:]).reshape(b * t, k, -1)  # (B*T, K, D)
            mask = mask[:, None].expand(b, t, k).reshape(b * t, k)  # (B*T, K)
        for cam in [] if self.oracle else self.cameras:
            tok = self.camera_token(cam, frames[cam].flatten(0, 1), f_l, mask)  # (B*T, cw)
            parts.append(tok.view(b, t, -1))
        if self.use_fl:
            parts.append(text_token[:, None].expand(b, t, -1))
        if self.use_fe:
            parts.append(self.proprio_embed((proprio - self.proprio_mean) / self.proprio_std))
        return torch.cat(parts, dim=-1)  # (B, T, W)

    def camera_token(self, cam: str, feat: torch.Tensor, f_l: torch.Tensor | None,
                     mask: torch.Tensor | None) -> torch.Tensor:
        """One camera's pooled token: feat (M, N, D) patches ((M, D) for dfp_cls), f_l (M, K, D) and
        mask (M, K) the text tokens (unused by dfp) -> (M, cw). Public so that probes
        (analysis.localise) read exactly what the policy reads."""
        if self.fusion == "dfp_cls":
            return self.vision_pool[cam](feat[:, None])  # one-token set
        if self.fusion == "dfp":
            return self.vision_pool[cam](feat + self.patch_pos)
        f_vl = self.extract[cam](f_l, feat)  # (M, K, D)
        return self.vision_pool[cam](f_vl, mask)

    def _window(self, batch: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """Batch with a time axis -> (normalised predictions (B, T, H, A), step_mask (B, T))."""
        proprio = lookup(batch, "proprio")
        if proprio is None or proprio.dim() != 3 or proprio.shape[-1] != self.proprio_dim:
            raise ValueError(f"'proprio' must be (B, T, {self.proprio_dim})")
        b, t = proprio.shape[:2]
        step_mask = lookup(batch, "step_mask")
        step_mask = (
            torch.ones(b, t, dtype=torch.bool, device=proprio.device) if step_mask is None else step_mask
        )
        text = self.text_features(batch) if self.needs_text else None
        if self.needs_text and text is None:
            raise KeyError("the batch must carry 'text' features or 'instruction' strings")
        tokens = self.step_tokens(self.frame_features(batch, 2), text, self.text_token(text), proprio.float())
        h, _ = self.transformer(tokens, step_mask.bool())
        return self.head(h).view(b, t, self.horizon, self.action_dim), step_mask.bool()

    # ----------------------------------------------------------------- training
    def forward(self, batch: Any) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        if self.inference_dtype != torch.float32:
            raise RuntimeError(
                f"the policy was cast to {self.inference_dtype} for inference (set_inference_dtype); "
                "train a float32 policy (set_inference_dtype(torch.float32) casts it back, with rounding)"
            )
        pred, step_mask = self._window(batch)  # (B, T, H, A)
        target = lookup(batch, "action_chunk")
        if target is None or target.shape != pred.shape:
            got = None if target is None else tuple(target.shape)
            raise ValueError(f"'action_chunk' must be {tuple(pred.shape)}, got {got}")
        target = (target.float() - self.action_mean) / self.action_std
        mask = step_mask[..., None].expand(pred.shape[:3])  # (B, T, H)
        chunk_mask = lookup(batch, "chunk_mask")
        if chunk_mask is not None:
            mask = mask & chunk_mask.bool()
        err = (pred - target).abs() * mask[..., None]  # (B, T, H, A)
        count = mask.sum().clamp(min=1)
        loss = err.sum() / (count * self.action_dim)
        info = {
            "loss": loss.detach(),
            "l1_pos": err[..., :3].sum().detach() / (count * 3),
            "l1_rot": err[..., 3:9].sum().detach() / (count * 6),
            "l1_grip": err[..., 9:].sum().detach() / count,
        }
        if self.fusion == "otter" and self.extract is not None:
            for cam, ext in self.extract.items():
                info[f"tau/{cam}"] = ext.tau.detach()
        return loss, info

    # ----------------------------------------------------------------- open-loop inference
    def unnormalize_action(self, a: torch.Tensor) -> torch.Tensor:
        return a * self.action_std + self.action_mean

    @torch.no_grad()
    def predict_action_chunk(self, obs: Any) -> torch.Tensor:
        proprio = lookup(obs, "proprio")
        if proprio is not None and proprio.dim() == 2:
            obs = _add_time_axis(obs, self)
        pred, step_mask = self._window(obs)  # (B, T, H, A)
        b, t = step_mask.shape
        last = (step_mask.long() * torch.arange(1, t + 1, device=pred.device)).argmax(1)  # (B,)
        return self.unnormalize_action(pred[torch.arange(b, device=pred.device), last])


def _add_time_axis(obs: Any, policy: OtterPolicy) -> dict:
    """A one-step obs (B, ...) as a context of one step (B, 1, ...)."""
    out: dict[Any, Any] = {"proprio": lookup(obs, "proprio")[:, None]}
    for key in ("text", "text_mask", "instruction"):
        val = lookup(obs, key)
        if val is not None:
            out[key] = val
    state = lookup(obs, "state")
    if state is not None:
        out["state"] = state[:, None]  # (B, 1, S)
    for cam in policy.cameras:
        for kind in ("patches", "cls", "pixels"):
            val = lookup(obs, (kind, cam))
            if val is not None:
                out[(kind, cam)] = val[:, None]
    return out


__all__ = ["OtterPolicy", "lookup"]
