"""One expert demonstration: the privileged expert run through an episode of the world's episode loop,
with DART noise on the executed actions, recorded as the dict ``DatasetWriter`` takes.

Why apart from ``collect``: what one demo contains (which frames, labels and success step) is
independent of how a mixture's episodes are scheduled, retried, parallelised and stored.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np


def episode_seed(seed: int, suite: str, episode: int, attempt: int) -> int:
    """Layout seed of one attempt; independent of the suite's position in the mixture."""
    ss = np.random.SeedSequence([seed, zlib.crc32(suite.encode()), episode, attempt])
    return int(ss.generate_state(1)[0] % (2**31 - 1))


@dataclass
class Attempt:
    """One expert rollout: the episode dict (as DatasetWriter takes it) and how it ended."""

    episode: dict[str, Any]
    success: bool
    reason: str


class DartNoise:
    """DART-style perturbation of the executed position (Laskey et al., 2017), one draw per episode.

    Why: a clean expert is always centred on its path, so the demos never show how to come back from
    an off-centre pose. Here the *executed* target is offset by a temporally correlated (AR(1)) xyz
    error whose scale is drawn per episode from U(0, scale), while the recorded label stays the
    expert's own target, which it computes from the perturbed state: the demos then show the error
    and its correction. ``scale == 0`` executes the expert's actions unchanged.
    """

    RHO = 0.8  # step-to-step correlation of the offset (0.5 s time constant at 10 Hz)
    Z_SHARE = 0.5  # vertical offsets are smaller: a low target would push the fingers into the table
    # The offset fades out below FADE_HI (m, gripper height) and is gone at FADE_LO: near the table a
    # perturbed descent knocks the object over or away and the expert then fails the episode (measured:
    # with a constant scale of 0.02 m, an episode of a sphere task failed all 5 attempts); the
    # off-centre approaches and carries that DART is for happen higher up.
    # ``fade=(lo, hi)`` moves that band (``data.dart_fade``), e.g. to perturb the last centimetres of
    # the descent as well; the attempts the expert then fails are retried by the collector.
    FADE_LO, FADE_HI = 0.05, 0.09

    def __init__(self, scale: float, seed: int, fade: tuple[float, float] | None = None):
        if not scale >= 0.0:
            raise ValueError(f"DART noise scale must be >= 0 (metres), got {scale}")
        self.fade_lo, self.fade_hi = check_fade(fade) if fade is not None else (self.FADE_LO, self.FADE_HI)
        self.rng = np.random.default_rng([int(seed), 7919])
        self.sigma = float(scale) * float(self.rng.uniform(0.0, 1.0)) if scale > 0 else 0.0
        self.offset = np.zeros(3)

    def perturb(self, ee: np.ndarray, target: np.ndarray) -> np.ndarray:
        """The action that drives to ``target`` moved by the current offset (10,), float32."""
        from otter_exp import geometry

        if self.sigma == 0.0:
            return geometry.delta_action(ee, target).astype(np.float32)
        innov = self.rng.normal(0.0, self.sigma, 3) * np.array([1.0, 1.0, self.Z_SHARE])
        self.offset = self.RHO * self.offset + np.sqrt(1 - self.RHO**2) * innov
        moved = np.asarray(target, dtype=np.float64).copy()
        fade = np.clip((ee[2] - self.fade_lo) / (self.fade_hi - self.fade_lo), 0.0, 1.0)
        moved[:3] += fade * self.offset
        return geometry.delta_action(ee, moved).astype(np.float32)


def check_fade(fade) -> tuple[float, float]:
    """``data.dart_fade`` as (lo, hi) metres of gripper height, 0 <= lo < hi."""
    try:
        lo, hi = (float(v) for v in fade)
    except (TypeError, ValueError):
        raise ValueError(f"data.dart_fade must be [lo, hi] gripper heights in metres, got {fade!r}") from None
    if not 0.0 <= lo < hi:  # also refuses NaN
        raise ValueError(f"data.dart_fade must be [lo, hi] with 0 <= lo < hi (metres), got {[lo, hi]}")
    return lo, hi


def rollout_expert(env, task_index: int, seed: int, *, post_success_steps: int = 0,
                   dart_noise: float = 0.0, dart_fade: tuple[float, float] | None = None,
                   defer_render: bool = True) -> Attempt:
    """Run the privileged expert for one episode of ``env`` (a TabletopTaskEnv) until it ends.

    Step t stores the observation before action t, the action and its absolute target; the final
    observation (after the last action) is not stored. After the scorer reports success the expert
    keeps acting (holding the release, retreating) for ``post_success_steps`` more recorded steps:
    without them no frame after the gripper opens is ever supervised. ``success_step`` is the index
    of the step whose action completed the task. ``dart_noise`` perturbs the executed actions
    (``DartNoise``, faded out over the gripper heights ``dart_fade``); the recorded actions and
    targets stay the expert's labels. ``defer_render=False`` renders every frame as the attempt runs
    (the same pixels; benchmarks/bench_collect.py compares the two).
    """
    # Render only what is kept: the attempt runs without rendering, keeping the few arrays a render
    # reads per frame (env.frame_snapshot); a successful one is then drawn from them, pixel for pixel
    # what rendering during the run gives. A failed attempt (retried with a new layout, ~15% of the
    # attempts at DART 4 cm, most of them run to the time limit) then costs its physics only.
    defer = defer_render and bool(getattr(env, "render_images", False)) and hasattr(env, "render_snapshot")
    if defer:
        env.render_images = False
    try:
        out = _run(env, task_index, seed, post_success_steps, DartNoise(dart_noise, seed, dart_fade), defer)
    finally:
        if defer:
            env.render_images = True
    if isinstance(out, Attempt):
        return out
    frames, proprio, actions, targets, states, res, first, success_step = out
    res = first if first is not None else res
    success = bool(res is not None and res.success)
    if success:
        reason = ""
    elif res is None:
        reason = "no steps"
    elif res.reason:
        reason = res.reason
    elif res.terminated:
        reason = f"task failed (score {res.score:g})"
    else:
        reason = "time limit"
    cams = list(env.cameras)
    if defer and success:
        frames = [env.render_snapshot(f) for f in frames]
    pixels = {c: np.stack([f[c] for f in frames]) for c in cams} if not defer or success else {}
    ep = {
        "pixels": pixels,  # camera -> (T, H, W, 3) uint8 ({} for a failed attempt rendered lazily)
        "proprio": np.stack(proprio).astype(np.float32),  # (T, 10)
        "action": np.stack(actions).astype(np.float32),  # (T, 10)
        "target": np.stack(targets).astype(np.float32),  # (T, 10)
        "task": env.task.name,
        "suite": env.suite.name,
        "instruction": env.instruction,
        "score": float(res.score) if res is not None else 0.0,
        "success": success,
        "success_step": int(success_step),
        "seed": int(seed),
    }
    if states:
        ep["state"] = np.stack(states).astype(np.float32)  # (T, S)
    return Attempt(ep, success, reason)


def _run(env, task_index: int, seed: int, post_success_steps: int, noise: DartNoise, defer: bool):
    """The episode loop of ``rollout_expert``: the recorded lists and how it ended, or an Attempt when
    the physics failed after success."""
    obs = env.reset(task_index, seed)
    frames = []  # per step: camera -> image, or the snapshot to render it from when deferred
    proprio, actions, targets = [], [], []
    states = []  # the privileged task state per step (envs.state), when the env observes one
    res, first, success_step = None, None, -1
    for t in range(env.max_steps + post_success_steps):
        frames.append(env.frame_snapshot() if defer else obs["pixels"])  # the frame before action t
        action, target = env.expert_action()
        proprio.append(obs["proprio"])
        if "state" in obs:
            states.append(obs["state"])
        actions.append(action)
        targets.append(target)
        executed = noise.perturb(obs["proprio"].astype(np.float64), target) if noise.sigma else action
        res = env.step(executed)
        obs = res.obs
        if first is None:
            if res.terminated or res.truncated:
                first = res
                if not res.success:
                    break
                success_step = t
        elif getattr(env, "reason", ""):  # physics failed after success: the later frames are not usable
            return Attempt({"task": env.task.name}, False, f"after success: {env.reason}")
        if first is not None and t - success_step >= post_success_steps:
            break
    return frames, proprio, actions, targets, states, res, first, success_step
