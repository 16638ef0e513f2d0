"""The records of an ``OtterPolicy``: its architecture, its trainable parameters by part (``stage=summary``),
the state a checkpoint holds, and the check that refuses a checkpoint of another architecture or
encoder, naming what differs.

Why a mixin of its own: what a checkpoint must record to be loaded safely (and what it must leave out:
a frozen encoder's weights, reloaded from their own source) is independent of what the policy
computes; ``runtime.checkpoint`` writes this state to disk.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

CHECKPOINT_FORMAT = "otter-policy/1"


class PolicyRecords:
    """``architecture`` / ``parameter_breakdown`` / ``checkpoint_state`` / ``load_checkpoint_state`` of
    an ``OtterPolicy`` (which provides the configs, the parts, the encoder and its own state dict)."""

    def parameter_breakdown(self) -> dict[str, int]:
        """Trainable parameters by part (the paper's Table 4 layout plus any trainable encoder)."""
        parts = {
            "transformer": self.transformer,
            "action_head": self.head,
            "proprio": self.proprio_embed,
            "state_embedding": self.state_embed,
            "vision_pooling": self.vision_pool,
            "text_pooling": self.text_pool,
            "temperatures" if self.fusion == "otter" else "xattn_fusion": self.extract,
            "encoder": self.encoder,
        }
        out = {}
        for name, mod in parts.items():
            if mod is not None:
                out[name] = sum(q.numel() for q in mod.parameters() if q.requires_grad)
        return out

    def architecture(self) -> dict[str, Any]:
        p, a = self.policy_cfg, self.ablation_cfg
        keys = (
            "n_layers",
            "n_heads",
            "mlp_dim",
            "context",
            "horizon",
            "pool_readouts",
            "pool_heads",
            "pool_blocks",
            "pool_mlp",
            "vision_pool_width",
            "text_pool_width",
            "proprio_width",
            "pos_embed",
        )
        arch = {k: getattr(p, k) for k in keys}
        arch.update(
            fusion=a.fusion,
            use_fe=bool(a.use_fe),
            use_fl=bool(a.use_fl),
            vision=a.vision,
            finetune_encoder=bool(a.finetune_encoder),
            feature_dim=self.feature_dim,
            cameras=list(self.cameras),
            grid=list(self.grid),
            proprio_dim=self.proprio_dim,
            action_dim=self.action_dim,
            token_width=self.token_width,
        )
        if self.oracle:  # only then: checkpoints of the other rows keep their architecture record
            arch.update(step_input="oracle_state", state_dim=self.state_dim)
        if self.transformer.rope:  # likewise: absolute-time checkpoints keep theirs
            arch.update(time_embed="rope")
        return arch

    def _saved_names(self) -> list[str]:
        """State-dict entries a checkpoint holds: everything but the encoder's frozen weights and buffers."""
        trainable_enc = {
            n for n, q in self.named_parameters() if n.startswith("encoder.") and q.requires_grad
        }
        return [n for n in self.state_dict() if not n.startswith("encoder.") or n in trainable_enc]

    def checkpoint_state(self) -> dict[str, Any]:
        sd = self.state_dict()
        weights = {n: sd[n].detach().cpu().contiguous() for n in self._saved_names()}
        enc = {"name": None, "weights_id": None, "trainable": False}
        if self.encoder is not None:
            enc = {
                "name": self.encoder.name,
                "weights_id": self.encoder.weights_id,
                "trainable": bool(self.encoder.trainable),
            }
        return {
            "format": CHECKPOINT_FORMAT,
            "arch": json.dumps(self.architecture(), sort_keys=True),
            "encoder": json.dumps(enc, sort_keys=True),
            "weights": weights,
        }

    def load_checkpoint_state(self, state: Mapping[str, Any]) -> None:
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"not an OTTER policy checkpoint (format {state.get('format')!r})")
        theirs, ours = json.loads(state["arch"]), json.loads(json.dumps(self.architecture(), sort_keys=True))
        diff = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
        if diff:
            lines = ", ".join(f"{k}: checkpoint={theirs.get(k)!r} policy={ours.get(k)!r}" for k in diff)
            raise ValueError(f"checkpoint is for another architecture ({lines})")
        enc = json.loads(state["encoder"])
        frozen = self.encoder is not None and not self.encoder.trainable and not enc.get("trainable")
        if frozen and enc.get("weights_id") and enc["weights_id"] != self.encoder.weights_id:
            raise ValueError(
                f"checkpoint was trained on encoder {enc['name']!r} (weights {enc['weights_id']}), "
                f"this policy has {self.encoder.name!r} (weights {self.encoder.weights_id})"
            )
        weights = state["weights"]
        expected = set(self._saved_names())
        missing, extra = expected - set(weights), set(weights) - expected
        if missing or extra:
            raise ValueError(
                f"checkpoint weights do not match: missing {sorted(missing)[:5]}, "
                f"unexpected {sorted(extra)[:5]}"
            )
        self.load_state_dict(dict(weights), strict=False)
