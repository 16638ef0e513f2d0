"""otter-exp: a research framework for OTTER (text-aware visual feature extraction VLA)."""

import os

# Headless MuJoCo needs an OpenGL platform; respect a user's choice, default to EGL.
os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

__version__ = "0.1.0"
