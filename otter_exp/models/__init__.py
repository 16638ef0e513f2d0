"""OTTER's models: encoders (open_clip / embedded / scratch ViT), Eq. 4 extraction, pooling, the causal
policy with its ablations and FLOP counts. See ``policy.py`` for the API."""

from otter_exp.models.encoders import Encoder, build_encoder, encoder_geometry, encoder_is_trainable
from otter_exp.models.flops import image_gflops
from otter_exp.models.policy import OtterPolicy

__all__ = [
    "Encoder",
    "OtterPolicy",
    "build_encoder",
    "encoder_geometry",
    "encoder_is_trainable",
    "image_gflops",
]
