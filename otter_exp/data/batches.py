"""Training batches: windows from the sampler, filled with cached features or raw pixels, text and labels.

One class serves every variant. With a frozen encoder it reads one of the K augmented views of each
frame from the feature cache; when the encoder trains (``finetune_clip``, ``no_clip_vision``) it reads
pixels and augments them here, before the encoder. The oracle-state row (``state=True``) reads the
dataset's privileged state (B, T, S) instead of any image input. All randomness comes from the
generator passed to ``next``, which the trainer checkpoints.
"""

from __future__ import annotations

import torch
from tensordict import NonTensorStack, TensorDict

from otter_exp.data.augment import Augment
from otter_exp.data.cache import FeatureCache
from otter_exp.data.windows import WindowSampler, action_chunks


class BatchSource:
    def __init__(
        self,
        dataset,
        *,
        context: int,
        horizon: int,
        batch_size: int,
        cameras: list[str],
        text: tuple[torch.Tensor, torch.Tensor],
        text_instructions: list[str],
        cache: FeatureCache | None = None,
        augment: Augment | None = None,
        text_features: bool = True,
        past_end: str = "mask",
        state: bool = False,
    ):
        missing = sorted(set(cameras) - set(dataset.cameras))
        if missing:
            raise ValueError(f"cameras {missing} are not in the dataset (it has {dataset.cameras})")
        eps = dataset.episodes
        self.sampler = WindowSampler(eps["start"].to_numpy(), eps["length"].to_numpy(), context, horizon,
                                     past_end=past_end)
        if self.sampler.num_frames != len(dataset):
            raise ValueError(f"episode table covers {self.sampler.num_frames} steps, dataset {len(dataset)}")
        self.dataset, self.cache, self.augment = dataset, cache, augment
        # False when the text tower trains: the policy then encodes "instruction" itself.
        self.text_features = text_features
        self.batch_size, self.cameras = batch_size, sorted(cameras)
        # Small per-step arrays live in RAM; pixels stay on disk.
        self.proprio = dataset.td["proprio"].clone()  # (N, 10)
        self.target = dataset.td["target"].clone()  # (N, 10)
        self.state = None
        if state:
            if not getattr(dataset, "state_dim", 0):
                raise ValueError(f"ablation.step_input=oracle_state: dataset {dataset.path} was recorded "
                                 "without the privileged state; recollect it")
            self.state = dataset.td["state"].clone()  # (N, S)
        self.text, self.text_mask = text  # (U, L, D), (U, L)
        pos = {s: i for i, s in enumerate(text_instructions)}
        ep_instr = eps["instruction"].astype(str).tolist()
        unknown = sorted({s for s in ep_instr if s not in pos})
        if unknown:
            raise ValueError(f"no text features for instructions {unknown[:3]}")
        self.instructions = ep_instr
        self.episode_text = torch.tensor([pos[s] for s in ep_instr], dtype=torch.long)  # (E,)

    @property
    def uses_cache(self) -> bool:
        return self.cache is not None

    def next(self, gen: torch.Generator) -> TensorDict:
        w = self.sampler.sample(self.batch_size, gen)
        b = self.batch_size
        ti = self.episode_text[w.episode]  # (B,)
        out = TensorDict(
            {
                "proprio": self.proprio[w.frames],  # (B, T, 10)
                "action_chunk": action_chunks(self.proprio, self.target, w),  # (B, T, H, 10)
                "chunk_mask": w.chunk_mask,  # (B, T, H)
                "step_mask": w.step_mask,  # (B, T)
            },
            batch_size=[b],
        )
        if self.text_features:
            out["text"] = self.text[ti]  # (B, L, D)
            out["text_mask"] = self.text_mask[ti]  # (B, L)
        else:  # the text tower trains: the policy encodes the instruction strings itself
            out["instruction"] = NonTensorStack(*[self.instructions[int(e)] for e in w.episode])
        if self.state is not None:  # oracle_state: no image input at all
            out["state"] = self.state[w.frames]  # (B, T, S)
        elif self.cache is not None:
            views = torch.randint(0, self.cache.views, w.frames.shape, generator=gen)  # (B, T)
            feats = self.cache.gather(w.frames, views)
            for cam in self.cameras:
                out["patches", cam] = feats["patches", cam]  # (B, T, P, D)
                out["cls", cam] = feats["cls", cam]  # (B, T, D)
        else:
            flat = w.frames.reshape(-1)
            for cam in self.cameras:
                pix = self.dataset.td["pixels", cam][flat]  # (B*T, H, W, 3) uint8
                if self.augment is not None:
                    pix = self.augment(pix, gen)
                out["pixels", cam] = pix.reshape(*w.frames.shape, *pix.shape[1:])  # (B, T, H, W, 3)
        return out
