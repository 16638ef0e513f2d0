"""The evaluator's envs: TorchRL's threaded env pool (``AsyncEnvPool``, threading backend) of single
world envs.

Why the pool: its threads step the envs at once (MuJoCo's physics and rendering release the GIL), so
8 envs on the machine's 2 cores ran at 107% of raw physics+render (the same envs stepped in turn,
with no policy), against 92% for the two env groups the evaluator had, 75-83% for one SerialEnv and
71-86% for ``ParallelEnv`` (``benchmarks/bench_rollout.py``, best of 8 interleaved rounds, load
average 7-10; docs/performance.md).

The pool's threads take whichever env is next, but an EGL context can be current in one thread
only, and MuJoCo's renderer leaves its context current after a render: the same env rendered by
another thread next fails with EGL_BAD_ACCESS. ``PooledEnv`` therefore releases the thread's current
context after every reset and step, so that any thread may render any env. The renders themselves
take turns (``envs.scene.GL_LOCK``): Mesa's software renderer segfaulted now and then when several
pool threads rendered at once; the physics steps still run in parallel.
"""

from __future__ import annotations

from functools import partial

from torchrl.envs import ThreadingAsyncEnvPool

from otter_exp.envs import scene
from otter_exp.envs.torchrl_env import TabletopEnv


def release_gl_context() -> None:
    """Make no EGL context current in this thread (a no-op unless MuJoCo renders through EGL)."""
    from mujoco import gl_context

    if gl_context.GLContext is None or "egl" not in gl_context.GLContext.__module__:
        return
    from mujoco import egl

    with scene.GL_LOCK:  # a GL call like any render (envs/scene.py)
        if egl.EGL_DISPLAY is not None and egl.EGL.eglGetCurrentContext():
            egl.EGL.eglMakeCurrent(egl.EGL_DISPLAY, egl.EGL.EGL_NO_SURFACE, egl.EGL.EGL_NO_SURFACE,
                                   egl.EGL.EGL_NO_CONTEXT)


class PartialSteps:
    """Mixin for an env in the pool: a step that ``env.rollout`` masks out (``"_step"`` False: its
    episode ended) returns TorchRL's skip placeholder, and a real step no longer carries ``"_step"``,
    so the pool can stack both (TorchRL's own ``step`` puts the mask back on the stepped env only, and
    the pool's dense stack then refuses the differing keys)."""

    def step(self, tensordict):
        run = tensordict.pop("_step", None)
        if run is not None and not bool(run.all()):
            # TorchRL's own placeholder for a skipped step (what EnvBase.step returns for one; a
            # private method: tests/evaluation's pool test fails if a TorchRL release changes it)
            return tensordict.set("next", self._skip_tensordict(tensordict))
        return super().step(tensordict)


class PooledEnv(PartialSteps, TabletopEnv):
    """The world's env, renderable from any thread: its GL context is released after each call."""

    def __init__(self, *args, **kwargs):
        try:
            super().__init__(*args, **kwargs)
        finally:
            release_gl_context()

    def _reset(self, tensordict=None, **kwargs):
        try:
            return super()._reset(tensordict, **kwargs)
        finally:
            release_gl_context()

    def _step(self, tensordict):
        try:
            return super()._step(tensordict)
        finally:
            release_gl_context()


class EnvPool(ThreadingAsyncEnvPool):
    """TorchRL's threaded pool that also closes its envs (its own ``close`` stops the threads only,
    leaving every env's MuJoCo model and GL renderers to the garbage collector)."""

    def close(self, *, raise_if_closed: bool = True) -> None:
        try:
            super().close(raise_if_closed=raise_if_closed)
        finally:
            for env in getattr(self, "envs", []):
                if not env.is_closed:
                    env.close()


def make_env_pool(task_suite: str, num_envs: int, *, seed: int = 0, **kwargs):
    """``num_envs`` world envs of a suite in a threaded ``EnvPool`` (batch size (num_envs,)): sub-env
    i seeded ``seed + i``, as ``make_batched_env`` seeds them. kwargs go to each env."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    return EnvPool([partial(PooledEnv, task_suite, seed=seed + i, **kwargs) for i in range(num_envs)])
