"""Periodic, atomic checkpoints: weights (safetensors), optimizer state (torch, weights_only-loadable)
and a JSON of step, RNG states, scheduler state and trainer counters.

A checkpoint is written into a hidden temporary directory, fsynced, then renamed to
``checkpoints/step_<N>``; ``checkpoints/latest.json`` is replaced atomically afterwards. A crash at
any point leaves either the previous checkpoint or the new one, never a half-written one. ``state.json``
records the sha256 of the weights and optimizer files; loading checks them first (a full read: a few
MB for the CPU policies, ~2 s per GB), so damage is reported by path before anything is loaded, and
``load_latest`` falls back to the previous kept checkpoint when the latest is damaged. Weights hold
only what the policy's ``checkpoint_state()`` returns (its trainable tensors and whatever
architecture description it adds): the frozen encoder is reloaded from its own source.
"""

from __future__ import annotations

import base64
import json
import logging
import os
import pickle
import random
import shutil
import socket
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from otter_exp.runtime.appfiles import AppFileError, read_json
from otter_exp.runtime.integrity import IntegrityError, check_digests, file_digest
from otter_exp.runtime.locks import is_own_or_dead
from otter_exp.runtime.rundir import atomic_write_text

CKPT_DIR = "checkpoints"  # a run directory's checkpoints
LATEST = "latest.json"
WEIGHTS = "weights.safetensors"
OPTIM = "optim.pt"
STATE = "state.json"
SEP = "/"

log = logging.getLogger(__name__)


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be loaded into this model (another architecture, corrupt, missing)."""


class DamagedCheckpointError(CheckpointError, IntegrityError):
    """A checkpoint whose files are unreadable or differ from the digests recorded when it was saved."""


# -- nested policy state <-> flat tensors + JSON -----------------------------------------------------


def _flatten(state: dict, prefix: str = "") -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    tensors, other = {}, {}
    for k, v in state.items():
        key = f"{prefix}{k}"
        if SEP in str(k):
            raise CheckpointError(f"checkpoint key {key!r} contains {SEP!r}")
        if isinstance(v, torch.Tensor):
            tensors[key] = v.detach().cpu().contiguous().clone()
        elif isinstance(v, dict) and v:
            t, o = _flatten(v, key + SEP)
            tensors.update(t)
            other.update(o)
        else:
            other[key] = v
    return tensors, other


def _unflatten(tensors: dict[str, torch.Tensor], other: dict[str, Any]) -> dict:
    out: dict = {}
    for flat, v in [*tensors.items(), *other.items()]:
        node = out
        *parents, leaf = flat.split(SEP)
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = v
    return out


def policy_state_to_files(state: dict, directory: Path) -> dict[str, Any]:
    """Write tensors to safetensors; return the non-tensor part (architecture description) for JSON."""
    tensors, other = _flatten(state)
    save_file(tensors, str(directory / WEIGHTS))
    return other


def load_policy_state(directory: str | Path) -> dict:
    directory = Path(directory)
    meta = _read_state(directory)
    try:
        tensors = load_file(str(directory / WEIGHTS))
    except (OSError, SafetensorError) as e:
        raise DamagedCheckpointError(f"checkpoint {directory} is damaged: {directory / WEIGHTS} cannot be "
                                     f"read ({type(e).__name__}: {e})") from e
    return _unflatten(tensors, meta["policy_meta"])


def _read_state(directory: Path) -> dict:
    try:
        return read_json(directory / STATE, "the checkpoint cannot be used")
    except (OSError, AppFileError) as e:
        raise DamagedCheckpointError(f"checkpoint {directory} is damaged: {e}") from e


def verify_checkpoint(directory: str | Path, state: dict | None = None) -> None:
    """Compare the weights and optimizer files with the sha256 recorded in state.json (checkpoints saved
    before digests were recorded are checked by parsing only); raise DamagedCheckpointError."""
    directory = Path(directory)
    state = _read_state(directory) if state is None else state
    digests = state.get("files") or {}
    check_digests({name: directory / name for name in digests}, digests, algo="sha256",
                  what=f"checkpoint {directory}", fix="this checkpoint cannot be used",
                  error=DamagedCheckpointError)


def check_compatible(policy, state: dict, where: Path) -> None:
    """Refuse a checkpoint whose tensors do not fit ``policy`` (names or shapes), before loading any.

    The policy's own ``load_checkpoint_state`` then checks its architecture description and encoder."""
    mine, _ = _flatten(policy.checkpoint_state())
    theirs, _ = _flatten(state)
    diffs = [k for k in sorted(set(mine) | set(theirs))
             if k not in mine or k not in theirs or mine[k].shape != theirs[k].shape]
    if diffs:
        show = ", ".join(diffs[:6]) + (" ..." if len(diffs) > 6 else "")
        raise CheckpointError(f"checkpoint {where} is of another architecture (tensors differ: {show})")


# -- RNG state -----------------------------------------------------------------------------------


def b64encode_tensor(t: torch.Tensor) -> str:
    return base64.b64encode(t.numpy().tobytes()).decode()


def b64decode_tensor(s: str) -> torch.Tensor:
    return torch.frombuffer(bytearray(base64.b64decode(s)), dtype=torch.uint8)


def rng_state(generators: dict[str, torch.Generator],
              torch_states: list[torch.Tensor] | None = None) -> dict[str, Any]:
    """Every RNG a resumed run needs: torch's global one (``torch_states``: one per DDP rank, gathered
    by the caller; this process's alone by default), CUDA's, numpy's, Python's and ``generators``."""
    np_state = np.random.get_state()
    states = torch_states if torch_states is not None else [torch.get_rng_state()]
    return {
        "torch": [b64encode_tensor(s) for s in states],
        "cuda": [b64encode_tensor(s) for s in torch.cuda.get_rng_state_all()] if torch.cuda.is_available()
        else [],
        "numpy": [np_state[0], np_state[1].tolist(), *np_state[2:]],
        "python": [random.getstate()[0], list(random.getstate()[1]), random.getstate()[2]],
        "generators": {k: b64encode_tensor(g.get_state()) for k, g in generators.items()},
    }


def set_rng_state(state: dict[str, Any], generators: dict[str, torch.Generator], rank: int = 0) -> None:
    """Restore ``rng_state``'s record; torch's global RNG gets rank ``rank``'s state."""
    per_rank = state["torch"] if isinstance(state["torch"], list) else [state["torch"]]  # str: one rank
    torch.set_rng_state(b64decode_tensor(per_rank[rank]))
    if state["cuda"] and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all([b64decode_tensor(s) for s in state["cuda"]])
    n = state["numpy"]
    np.random.set_state((n[0], np.asarray(n[1], dtype=np.uint32), *n[2:]))
    p = state["python"]
    random.setstate((p[0], tuple(p[1]), p[2]))
    missing = set(generators) - set(state["generators"])
    if missing:
        raise CheckpointError(f"checkpoint lacks RNG state for {sorted(missing)}")
    for k, g in generators.items():
        g.set_state(b64decode_tensor(state["generators"][k]))


# -- save / load -----------------------------------------------------------------------------------


def _fsync_dir(path: Path) -> None:
    for f in path.iterdir():
        with open(f, "rb") as fh:
            os.fsync(fh.fileno())


def save_checkpoint(
    ckpt_root: str | Path,
    *,
    step: int,
    policy,
    optimizer: torch.optim.Optimizer,
    scheduler,
    generators: dict[str, torch.Generator],
    torch_states: list[torch.Tensor] | None = None,
    extra: dict[str, Any] | None = None,
    keep: int = 2,
    final: bool = False,
) -> Path:
    """Write checkpoint ``step`` atomically; keep the newest ``keep`` periodic ones (and any final one)."""
    root = Path(ckpt_root)
    root.mkdir(parents=True, exist_ok=True)
    name = f"step_{step:07d}"
    tmp = root / f".tmp-{name}-{socket.gethostname()}-{os.getpid()}"  # whose it is: see _prune
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    policy_meta = policy_state_to_files(policy.checkpoint_state(), tmp)
    torch.save(optimizer.state_dict(), tmp / OPTIM)
    state = {
        "step": step,
        "final": final,
        "files": {name: file_digest(tmp / name) for name in (WEIGHTS, OPTIM)},
        "policy_meta": policy_meta,
        "scheduler": scheduler.state_dict(),
        "rng": rng_state(generators, torch_states),
        "extra": extra or {},
    }
    (tmp / STATE).write_text(json.dumps(state, default=_json_default))
    _fsync_dir(tmp)
    dst = root / name
    if dst.exists():  # the same step written again (e.g. SIGTERM right after a periodic save)
        shutil.rmtree(dst)
    os.replace(tmp, dst)
    atomic_write_text(root / LATEST, json.dumps({"step": step, "dir": name, "final": final}))
    _prune(root, keep)
    return dst


def weights_digest(ckpt_dir: str | Path) -> str:
    """The first 16 hex digits of the sha256 of a checkpoint's weights (a full read): what a run records
    for its final weights in products.json and compares before it evaluates them."""
    return file_digest(Path(ckpt_dir) / WEIGHTS, "sha256", 16)


def _json_default(o):
    if isinstance(o, torch.Tensor):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"cannot store {type(o).__name__} in a checkpoint's JSON")


def _is_final(ckpt: Path) -> bool:
    try:
        return bool(json.loads((ckpt / STATE).read_text()).get("final"))
    except (OSError, ValueError):  # a damaged checkpoint counts as periodic: pruned in its turn
        return False


def _prune(root: Path, keep: int) -> None:
    latest = json.loads((root / LATEST).read_text())["dir"]
    ckpts = sorted(p for p in root.glob("step_*") if p.is_dir())
    periodic = [p for p in ckpts if not _is_final(p)]
    for p in periodic[:-keep] if keep > 0 else periodic:
        if p.name != latest:
            shutil.rmtree(p, ignore_errors=True)
    for p in root.glob(".tmp-*"):  # own leftovers, or a crashed writer's; never a live process's
        if _tmp_removable(p.name):
            shutil.rmtree(p, ignore_errors=True)


def _tmp_removable(name: str) -> bool:
    """``.tmp-<step>-<host>-<pid>``: this process's, or one whose writer ran here and is gone."""
    head, _, pid = name.rpartition("-")
    host = socket.gethostname()
    return pid.isdigit() and head.endswith(f"-{host}") and is_own_or_dead(int(pid), host)


def _latest_name(ckpt_root: Path) -> str | None:
    f = ckpt_root / LATEST
    if not f.is_file():
        return None
    fix = ("rerun training (stage=train): it falls back to the newest intact checkpoint and rewrites it, "
           f"or remove {f} to start over")
    try:
        return str(read_json(f, fix)["dir"])
    except (KeyError, TypeError) as e:
        raise CheckpointError(f"{f} is damaged (no 'dir'); {fix}") from e


def latest_checkpoint(ckpt_root: str | Path) -> Path | None:
    """The checkpoint ``latest.json`` names (None if there is none); raises if it is missing."""
    name = _latest_name(Path(ckpt_root))
    if name is None:
        return None
    d = Path(ckpt_root) / name
    if not (d / STATE).is_file():
        raise CheckpointError(f"{Path(ckpt_root) / LATEST} names {d}, which is missing; rerun training "
                              "(stage=train): it resumes from the newest checkpoint left, or starts over")
    return d


def checkpoint_candidates(ckpt_root: str | Path) -> list[Path]:
    """Every checkpoint of ``ckpt_root``, newest first: the one ``latest.json`` names, then the others
    by decreasing step. A damaged or missing ``latest.json`` is reported and skipped."""
    root = Path(ckpt_root)
    try:
        name = _latest_name(root)
    except (CheckpointError, AppFileError) as e:
        log.warning("train: %s", e)
        name = None
    rest = sorted((p for p in root.glob("step_*") if p.is_dir() and p.name != name), reverse=True)
    first = [root / name] if name is not None and (root / name).is_dir() else []
    return first + rest


def has_checkpoint(ckpt_root: str | Path) -> bool:
    """Whether training would resume (or fail on damage) rather than start: a checkpoint folder exists."""
    return any(p.is_dir() for p in Path(ckpt_root).glob("step_*"))


def load_latest(ckpt_root: str | Path, **objects) -> tuple[Path | None, dict | None]:
    """Load the newest intact checkpoint of ``ckpt_root`` into ``objects`` (``load_checkpoint``'s
    keywords) -> (its directory, its JSON state), or (None, None) when there is none. A damaged one is
    reported by path and the previous kept one is tried, saying so; if every one is damaged, raise."""
    damaged = []
    for ckpt in checkpoint_candidates(ckpt_root):
        try:
            state = load_checkpoint(ckpt, **objects)
        except DamagedCheckpointError as e:
            damaged.append(str(e))
            log.warning("train: %s; trying the previous kept checkpoint", e)
            continue
        if damaged:
            log.warning("train: fell back to %s (step %d): the newer checkpoint is damaged", ckpt,
                        state["step"])
        return ckpt, state
    if damaged:
        raise CheckpointError(f"every checkpoint under {ckpt_root} is damaged ({'; '.join(damaged)}); "
                              f"remove {ckpt_root} to train from the start")
    return None, None


def _policy_load(policy, state: dict, directory: Path) -> None:
    try:
        policy.load_checkpoint_state(state)
    except (ValueError, KeyError) as e:
        raise CheckpointError(f"checkpoint {directory} is of another architecture: {e}") from e


def load_checkpoint(
    directory: str | Path,
    *,
    policy,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler=None,
    generators: dict[str, torch.Generator] | None = None,
    rank: int = 0,
) -> dict[str, Any]:
    """Restore what was saved into the given objects; returns the JSON state (step, extra ...).
    ``rank``: whose torch RNG state to restore (with ``generators``)."""
    directory = Path(directory)
    state = _read_state(directory)
    verify_checkpoint(directory, state)  # before anything is loaded: damage leaves the objects as they were
    try:
        policy_state = load_policy_state(directory)
    except (OSError, ValueError) as e:
        raise CheckpointError(f"cannot read checkpoint {directory}: {e}") from e
    try:
        check_compatible(policy, policy_state, directory)
    except CheckpointError:
        _policy_load(policy, policy_state, directory)  # its architecture check names what differs
        raise
    _policy_load(policy, policy_state, directory)
    if optimizer is not None:
        try:
            optim_state = torch.load(directory / OPTIM, weights_only=True)
        except (OSError, RuntimeError, EOFError, ValueError, pickle.UnpicklingError) as e:
            raise DamagedCheckpointError(f"checkpoint {directory} is damaged: {directory / OPTIM} cannot be "
                                         f"read ({type(e).__name__}: {e})") from e
        optimizer.load_state_dict(optim_state)
    if scheduler is not None:
        scheduler.load_state_dict(state["scheduler"])
    if generators is not None:
        set_rng_state(state["rng"], generators, rank)
    return state
