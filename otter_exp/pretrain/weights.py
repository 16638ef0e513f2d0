"""Write trained weights as fp16 safetensors and record them in the shipped manifest.

Why a manifest: the loader (models/embedded.py) refuses a file whose sha256 differs from the one
recorded here, and the record says how the file was made (settings, corpus seed, training summary).
"""

from __future__ import annotations

import fcntl
import json
import shutil
import tempfile
from pathlib import Path

import torch
from safetensors.torch import save_file

from otter_exp.models.embedded import ASSETS, MANIFEST, WEIGHTS_DIR
from otter_exp.runtime.integrity import file_digest


def save_fp16(model: torch.nn.Module, path: str | Path) -> Path:
    """State dict as half precision (float tensors only), contiguous, in one safetensors file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sd = {k: (v.half() if v.is_floating_point() else v).contiguous() for k, v in model.state_dict().items()}
    save_file(sd, str(path))
    return path


def lineage(init: str | None, command: str, model: str | None = None) -> dict:
    """Provenance of a run that starts from another run's weights: what it continued from, and the chain
    of commands that regenerates it from nothing.

    Why: a size whose ``init`` is a run folder's file (data_cache/pretrain/runs/NAME/...) cannot be remade
    by its own command on a fresh clone; the manifest's ``regenerate`` field lists the runs in order, and
    the loader's "missing or corrupt" error prints it. ``command``: this run's own. Returns
    ``{"regenerate": ...}`` plus ``continued_from`` when ``init`` is such a file. ``init="shipped"`` with
    ``model`` given reads that model's shipped file, before this run replaces it: shipping would
    otherwise leave a chain that starts from the new weights themselves.
    """
    if init == "shipped" and model is not None and (WEIGHTS_DIR / f"{model}.safetensors").is_file():
        return _shipped_lineage(WEIGHTS_DIR / f"{model}.safetensors", command)
    path = Path(init) if init and init not in ("none", "shipped") else None
    run = path.parent if path is not None else None
    files = ("config.yaml", "summary.json")
    if run is None or not path.is_file():
        # The init file is gone (a lost data cache): a shipped chain may still record the run that made it,
        # as a shipped model's own entry or as a link further down a chain.
        top = _shipped_entry(run.name) if run is not None and run.name else None
        if top is not None:
            entry, chain = _as_link(top)
            return {"continued_from": entry, "regenerate": f"{chain} && {command}"}
        rec = _recorded_run(name=run.name) if run is not None and run.name else None
        if rec is None:
            return {"regenerate": command}
        return {"continued_from": rec, "regenerate": f"{_chain(rec)} && {command}"}
    if not all((run / f).is_file() for f in files):
        return _shipped_lineage(path, command)
    import yaml

    cfg = yaml.safe_load((run / "config.yaml").read_text())
    own = f"python -m otter_exp.pretrain_encoder size={cfg['size']['name']} ship=false"  # that run's command
    parent = lineage(cfg["size"].get("init"), own)
    done = json.loads((run / "summary.json").read_text())["train"]
    entry = {
        "sha256": file_digest(path, "sha256"),
        "command": own,
        "images_seen": done.get("images_seen"),
        "minutes": done.get("minutes"),
    }
    if "continued_from" in parent:
        entry["continued_from"] = parent["continued_from"]
    return {"continued_from": entry, "regenerate": f"{parent['regenerate']} && {command}"}


def _recorded_run(name: str | None = None, sha256: str | None = None) -> dict | None:
    """The record of run ``size=name`` (or of the weights with checksum ``sha256``) anywhere in a shipped
    model's chain (``continued_from`` nests), or None: what is known of a run whose folder or weights no
    longer exist, or whose weights were shipped and later trained on."""
    want = f"python -m otter_exp.pretrain_encoder size={name} ship=false"
    manifest = json.loads(MANIFEST.read_text()) if MANIFEST.exists() else {}
    for entry in manifest.values():
        node = entry.get("continued_from") if isinstance(entry, dict) else None
        while node:
            if (name is not None and node.get("command") == want) or (
                    sha256 is not None and node.get("sha256") == sha256):
                return node
            node = node.get("continued_from")
    return None


def _chain(node: dict) -> str:
    """The commands of a ``continued_from`` record and its ancestors, oldest first."""
    commands = []
    while node:
        commands.append(node["command"])
        node = node.get("continued_from")
    return " && ".join(reversed(commands))


def _shipped_entry(name: str) -> dict | None:
    """The manifest entry of the model shipped by run ``size=name`` (with or without ``ship=false``)."""
    commands = {f"python -m otter_exp.pretrain_encoder size={name}" + tail for tail in ("", " ship=false")}
    manifest = json.loads(MANIFEST.read_text()) if MANIFEST.exists() else {}
    match = [e for e in manifest.values() if isinstance(e, dict) and e.get("command") in commands]
    return match[0] if match else None


def _as_link(rec: dict) -> tuple[dict, str]:
    """A shipped manifest entry as a link of another run's chain (its command with ``ship=false``, so that
    regenerating does not ship it) and the chain of commands that ends with it."""
    done = rec.get("train_summary", {})
    own = rec["command"] if "ship=false" in rec["command"] else f"{rec['command']} ship=false"
    entry = {
        "sha256": rec.get("sha256"),
        "command": own,
        "images_seen": done.get("images_seen"),
        "minutes": done.get("minutes"),
    }
    if "continued_from" in rec:
        entry["continued_from"] = rec["continued_from"]
    chain = rec.get("regenerate", rec["command"])
    chain = chain[: -len(rec["command"])] + own if chain.endswith(rec["command"]) else chain
    return entry, chain


def _shipped_lineage(path: Path, command: str) -> dict:
    """Lineage of an init file that is a copy of shipped weights (a fresh clone has the asset but not the
    run folder that made it): the manifest entry with the same checksum holds that run's record."""
    digest = file_digest(path, "sha256")
    manifest = json.loads(MANIFEST.read_text()) if MANIFEST.exists() else {}
    match = [e for e in manifest.values() if e.get("sha256") == digest and e.get("command")]
    if not match:
        rec = _recorded_run(sha256=digest)  # an earlier link of a shipped chain
        if rec is None:
            return {"regenerate": command}
        return {"continued_from": rec, "regenerate": f"{_chain(rec)} && {command}"}
    entry, chain = _as_link(match[0])
    return {"continued_from": entry, "regenerate": f"{chain} && {command}"}


def ship(weights: str | Path, model: str, provenance: dict) -> dict:
    """Copy ``weights`` into otter_exp/assets/weights and record its checksum (under a file lock)."""
    WEIGHTS_DIR.mkdir(parents=True, exist_ok=True)
    dest = WEIGHTS_DIR / f"{model}.safetensors"
    shutil.copyfile(weights, dest)
    entry = {
        "file": str(dest.relative_to(ASSETS)),
        "sha256": file_digest(dest, "sha256"),
        "bytes": dest.stat().st_size,
        "dtype": "float16",
        **provenance,
    }
    with open(Path(tempfile.gettempdir()) / "otter-emb-weights.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        manifest = json.loads(MANIFEST.read_text()) if MANIFEST.exists() else {}
        manifest[model] = entry
        MANIFEST.write_text(json.dumps(dict(sorted(manifest.items())), indent=1) + "\n")
    return entry
