"""Image augmentation applied before the encoder, with the paper's values (Table 5).

Random resized crop (aspect ratio in ``crop_ratio``, area in ``crop_scale``), brightness (additive
delta), contrast and saturation (multiplicative factors) and hue (a rotation of the chroma plane by a
fraction of the colour circle). Every parameter is drawn per image from an explicit
``torch.Generator``, so that the feature cache is reproducible and training from pixels resumes
bit-exactly. The whole batch is processed with one ``grid_sample`` and a few tensor ops: no Python loop
over images, which matters when finetuning runs B x T x cameras images through it at every step.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class AugmentParams:
    crop_ratio: tuple[float, float] = (0.9, 1.1)
    crop_scale: tuple[float, float] = (0.8, 1.0)
    brightness: float = 0.2
    contrast: tuple[float, float] = (0.8, 1.2)
    saturation: tuple[float, float] = (0.8, 1.2)
    hue: float = 0.1

    @classmethod
    def from_train_cfg(cls, train) -> AugmentParams:
        return cls(
            crop_ratio=tuple(float(x) for x in train.crop_ratio),
            crop_scale=tuple(float(x) for x in train.get("crop_scale", (0.8, 1.0))),
            brightness=float(train.brightness),
            contrast=tuple(float(x) for x in train.contrast),
            saturation=tuple(float(x) for x in train.saturation),
            hue=float(train.hue),
        )

    def __post_init__(self):
        for name in ("crop_ratio", "crop_scale", "contrast", "saturation"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"augment {name}={[lo, hi]}: need 0 < low <= high")
        if self.crop_scale[1] > 1:
            raise ValueError(f"augment crop_scale={list(self.crop_scale)}: the area fraction cannot exceed 1")
        if not 0 <= self.brightness <= 1 or not 0 <= self.hue <= 0.5:
            raise ValueError("augment brightness must lie in [0, 1] and hue in [0, 0.5]")

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


# RGB <-> YIQ: hue rotation is a rotation of the (I, Q) plane, which keeps luma fixed.
_RGB2YIQ = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
_YIQ2RGB = torch.linalg.inv(_RGB2YIQ)
_LUMA = torch.tensor([0.299, 0.587, 0.114])


def _uniform(n: int, lo: float, hi: float, gen: torch.Generator) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=gen)


class Augment:
    """Callable on uint8 images (..., H, W, 3) -> augmented uint8 images of the same shape."""

    def __init__(self, params: AugmentParams):
        self.params = params

    def sample(self, n: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
        """Draw the per-image parameters (all on the CPU, so the stream is device independent)."""
        p = self.params
        log_r = _uniform(n, math.log(p.crop_ratio[0]), math.log(p.crop_ratio[1]), gen)
        area = _uniform(n, *p.crop_scale, gen)
        ratio = log_r.exp()
        # Crop size as a fraction of the image side; clipped to fit inside the image.
        w = (area * ratio).sqrt().clamp(max=1.0)
        h = (area / ratio).sqrt().clamp(max=1.0)
        cx = (1 - w) * torch.rand(n, generator=gen) + w / 2
        cy = (1 - h) * torch.rand(n, generator=gen) + h / 2
        return {
            "w": w, "h": h, "cx": cx, "cy": cy,
            "brightness": _uniform(n, -p.brightness, p.brightness, gen),
            "contrast": _uniform(n, *p.contrast, gen),
            "saturation": _uniform(n, *p.saturation, gen),
            "hue": _uniform(n, -p.hue, p.hue, gen),
        }

    def __call__(self, images: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        if images.dtype != torch.uint8 or images.shape[-1] != 3 or images.dim() < 4:
            raise ValueError(f"Augment expects uint8 (..., H, W, 3) images, got {images.dtype} "
                             f"{tuple(images.shape)}")
        lead, (H, W) = images.shape[:-3], images.shape[-3:-1]
        x = images.reshape(-1, H, W, 3)
        n = x.shape[0]
        s = {k: v.to(images.device) for k, v in self.sample(n, gen).items()}
        x = x.permute(0, 3, 1, 2).float() / 255.0  # (n, 3, H, W)

        # Random resized crop: an affine grid mapping the output onto the crop box (align_corners=False).
        theta = torch.zeros(n, 2, 3, device=x.device)
        theta[:, 0, 0] = s["w"]
        theta[:, 1, 1] = s["h"]
        theta[:, 0, 2] = 2 * s["cx"] - 1
        theta[:, 1, 2] = 2 * s["cy"] - 1
        grid = F.affine_grid(theta, (n, 3, H, W), align_corners=False)
        x = F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)

        x = (x + s["brightness"].view(n, 1, 1, 1)).clamp(0, 1)
        luma = _LUMA.to(x).view(1, 3, 1, 1)
        mean = (x * luma).sum(1, keepdim=True).mean((2, 3), keepdim=True)  # (n, 1, 1, 1)
        x = ((x - mean) * s["contrast"].view(n, 1, 1, 1) + mean).clamp(0, 1)
        gray = (x * luma).sum(1, keepdim=True)  # (n, 1, H, W)
        x = ((x - gray) * s["saturation"].view(n, 1, 1, 1) + gray).clamp(0, 1)

        # Hue: rotate (I, Q) by 2*pi*delta, as a per-image 3x3 colour matrix.
        ang = 2 * math.pi * s["hue"]
        rot = torch.zeros(n, 3, 3, device=x.device)
        rot[:, 0, 0] = 1
        rot[:, 1, 1], rot[:, 1, 2] = ang.cos(), -ang.sin()
        rot[:, 2, 1], rot[:, 2, 2] = ang.sin(), ang.cos()
        m = _YIQ2RGB.to(x) @ rot @ _RGB2YIQ.to(x)  # (n, 3, 3)
        x = torch.einsum("nij,njhw->nihw", m, x).clamp(0, 1)

        out = (x * 255.0).round().to(torch.uint8).permute(0, 2, 3, 1)  # (n, H, W, 3)
        return out.reshape(*lead, H, W, 3)
