"""Test-only stand-ins with the encoder and policy APIs the app relies on (never shipped).

They are small and deterministic so that the trainer, cache and evaluator can be tested for what they
do (masks, resumption, checkpoints, CSVs) independently of the real model's speed.
"""

from __future__ import annotations

import hashlib

import torch
import torch.nn as nn
import torch.nn.functional as F
from tensordict import TensorDict


class FakeEncoder(nn.Module):
    """preprocess -> (B,3,S,S); encode_image -> patches (B, 4, D), cls (B, D); encode_text -> (B, K, D)."""

    def __init__(self, dim: int = 8, size: int = 16, trainable: bool = False, seed: int = 0):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.proj = nn.Parameter(torch.randn(3, dim, generator=g))
        self.words = nn.Parameter(torch.randn(64, dim, generator=g))
        self.size, self.feature_dim, self.grid, self.trainable = size, dim, (2, 2), trainable
        self.requires_grad_(trainable)

    @property
    def weights_id(self) -> str:
        h = hashlib.sha256(self.proj.detach().numpy().tobytes() + self.words.detach().numpy().tobytes())
        return "fake-" + h.hexdigest()[:12]

    def preprocess(self, images: torch.Tensor) -> torch.Tensor:
        x = images.permute(0, 3, 1, 2).float() / 255.0  # (B, 3, H, W)
        return F.interpolate(x, size=(self.size, self.size), mode="bilinear", align_corners=False)

    def encode_image(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        pooled = F.adaptive_avg_pool2d(x, self.grid).flatten(2).transpose(1, 2)  # (B, 4, 3)
        patches = F.normalize(pooled @ self.proj, dim=-1)  # (B, 4, D)
        return {"patches": patches, "cls": patches.mean(1)}

    def encode_text(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        k = 3
        ids = torch.zeros(len(texts), k, dtype=torch.long)
        mask = torch.zeros(len(texts), k, dtype=torch.bool)
        for i, t in enumerate(texts):
            ws = t.split()[:k]
            for j, w in enumerate(ws):
                ids[i, j] = int(hashlib.md5(w.encode()).hexdigest(), 16) % 64
                mask[i, j] = True
        return F.normalize(self.words[ids], dim=-1), mask


class FakePolicy(nn.Module):
    """An MLP over (cls features, pooled text, proprio) predicting the H-step chunk of each step."""

    def __init__(self, encoder: FakeEncoder, cameras: list[str], horizon: int = 2, context: int = 2,
                 hidden: int = 16, exec_horizon: int = 1):
        super().__init__()
        self.encoder, self.cameras, self.horizon, self.context = encoder, sorted(cameras), horizon, context
        d = encoder.feature_dim
        self.net = nn.Sequential(nn.Linear(d * len(cameras) + d + 10, hidden), nn.LayerNorm(hidden),
                                 nn.GELU(), nn.Dropout(0.1), nn.Linear(hidden, horizon * 10))
        self.logit_scale = nn.Parameter(torch.tensor(2.0))
        self.exec_horizon = exec_horizon
        self.register_buffer("action_mean", torch.zeros(10), persistent=False)  # the device, for actors

    def set_stats(self, stats: dict) -> None:
        self.stats = stats

    def signature(self) -> dict:
        return {"kind": "fake", "horizon": self.horizon, "hidden": self.net[0].out_features,
                "cameras": self.cameras}

    def _features(self, batch) -> torch.Tensor:
        feats = []
        for cam in self.cameras:
            if ("cls", cam) in batch.keys(include_nested=True):
                feats.append(batch["cls", cam].float())  # (B, T, D), cached as fp16
            else:
                pix = batch["pixels", cam]  # (B, T, H, W, 3)
                b, t = pix.shape[:2]
                enc = self.encoder.encode_image(self.encoder.preprocess(pix.flatten(0, 1)))
                feats.append(enc["cls"].reshape(b, t, -1))
        text, mask = batch["text"], batch["text_mask"].float()  # (B, K, D), (B, K)
        pooled = (text * mask[..., None]).sum(1) / mask.sum(1, keepdim=True).clamp(min=1)  # (B, D)
        t = feats[0].shape[1]
        return torch.cat([*feats, pooled[:, None].expand(-1, t, -1) * self.logit_scale, batch["proprio"]], -1)

    def forward(self, batch):
        pred = self.net(self._features(batch)).unflatten(-1, (self.horizon, 10))  # (B, T, H, 10)
        m = (batch["chunk_mask"] & batch["step_mask"][..., None]).float()  # (B, T, H)
        err = ((pred - batch["action_chunk"]) ** 2).mean(-1)  # (B, T, H)
        loss = (err * m).sum() / m.sum().clamp(min=1)
        return loss, {"mse": loss.detach()}

    # -- inference ---------------------------------------------------------------------------------
    def init_state(self, instructions: list[str] | None = None, batch: int | None = None) -> TensorDict:
        """The closed-loop state of a batch of envs as a TensorDict (the policy keeps none itself)."""
        text, mask = self.encoder.encode_text(list(instructions))
        b = len(instructions)
        return TensorDict({"text": text, "text_mask": mask, "plan": torch.zeros(b, self.horizon, 10),
                           "i": torch.full((b,), self.exec_horizon)}, batch_size=[b])

    @torch.no_grad()
    def step(self, obs, state: TensorDict) -> tuple[torch.Tensor, TensorDict]:
        b = obs["proprio"].shape[0]
        plan, i = state["plan"], int(state["i"][0])
        if i >= self.exec_horizon:
            batch = TensorDict({"text": state["text"], "text_mask": state["text_mask"],
                                "proprio": obs["proprio"][:, None]}, batch_size=[b])
            for cam in self.cameras:
                batch["pixels", cam] = obs["pixels", cam][:, None]
            plan, i = self.net(self._features(batch))[:, 0].unflatten(-1, (self.horizon, 10)), 0
        return plan[:, i], state.update({"plan": plan, "i": torch.full((b,), i + 1)})

    # -- checkpoints -------------------------------------------------------------------------------
    def checkpoint_state(self) -> dict:
        weights = {k: v for k, v in self.state_dict().items()
                   if self.encoder.trainable or not k.startswith("encoder.")}
        return {"signature": self.signature(), "weights": weights}

    def load_checkpoint_state(self, state: dict) -> None:
        if state["signature"] != self.signature():
            raise ValueError(f"checkpoint of another architecture: {state['signature']}")
        self.load_state_dict(state["weights"], strict=False)


def synthetic_dataset(path, *, episodes: int = 3, length: int = 7, cameras=("primary", "wrist"),
                      image_size: int = 12, seed: int = 0):
    """A small on-disk DemoDataset of kinematically consistent random episodes."""
    import numpy as np

    from otter_exp.data.dataset import DatasetWriter, synthetic_episode

    rng = np.random.default_rng(seed)
    with DatasetWriter(path, cameras=cameras, image_size=image_size, meta={"suite": "synthetic"}) as w:
        for e in range(episodes):
            w.add_episode(synthetic_episode(rng, length=length + e, cameras=cameras, image_size=image_size,
                                            task=f"task{e % 2}", instruction=f"pick the thing {e % 2}"))
        return w.finalize()
