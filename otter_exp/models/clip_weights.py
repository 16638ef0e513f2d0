"""CLIP weights for ``build_encoder``: open_clip tags, local checkpoints in open_clip or OpenAI format,
offline caches, and the check at start that they can be had without a download.

Why a module of its own: finding and reading weights offline (TorchScript archives, wrapped training
checkpoints, QuickGELU for OpenAI's weights) is independent of how the towers are run for OTTER's
features (``encoders.py``).
"""

from __future__ import annotations

import contextlib
import os
import zipfile
from typing import Any

import open_clip
import torch
from open_clip.constants import HF_SAFE_WEIGHTS_NAME, HF_WEIGHTS_NAME

from otter_exp.config import cfg_get

NO_WEIGHTS_HELP = (
    "pretrained weights for {model!r} ({pretrained!r}) cannot be had offline. Provide them one of these "
    "ways: encoder.pretrained=/path/to/checkpoint (open_clip .bin/.pt/.safetensors or OpenAI .pt); "
    "encoder.cache_dir=/path/to/an/open_clip/or/hf/cache holding the download; "
    "encoder.pretrained=none for random init (tests, FLOP counting); or, with network access, "
    "OTTER_ALLOW_DOWNLOAD=1 to let open_clip download them."
)


@contextlib.contextmanager
def _hub_offline():
    """No network retries: open_clip's hub lookup otherwise retries for ~46 s before failing."""
    old_env = os.environ.get("HF_HUB_OFFLINE")
    os.environ["HF_HUB_OFFLINE"] = "1"
    try:
        from huggingface_hub import constants
    except ImportError:  # pragma: no cover - open_clip installs it
        constants = None
    old = getattr(constants, "HF_HUB_OFFLINE", None)
    if constants is not None:
        constants.HF_HUB_OFFLINE = True
    try:
        yield
    finally:
        if constants is not None:
            constants.HF_HUB_OFFLINE = old
        if old_env is None:
            os.environ.pop("HF_HUB_OFFLINE", None)
        else:
            os.environ["HF_HUB_OFFLINE"] = old_env


def _is_torchscript(path: str) -> bool:
    """OpenAI's CLIP checkpoints are TorchScript archives: zip files with a ``constants.pkl``."""
    if not zipfile.is_zipfile(path):
        return False
    with zipfile.ZipFile(path) as zf:
        return any(name.endswith("/constants.pkl") for name in zf.namelist())


# Entries of the state dict of OpenAI's TorchScript CLIP that are no weights (OpenAI drops them too).
OPENAI_METADATA = ("input_resolution", "context_length", "vocab_size")


def read_state_dict(path: str) -> tuple[dict[str, torch.Tensor], bool]:
    """(tensors, wrapped) of a non-TorchScript checkpoint; wrapped: a training checkpoint as open_clip
    writes it ({"state_dict": ...}, or DDP's ``module.`` prefixes)."""
    if str(path).endswith(".safetensors"):
        from safetensors.torch import load_file

        return load_file(path, device="cpu"), False
    obj = torch.load(path, map_location="cpu", weights_only=True)
    wrapped = isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict)
    state = obj["state_dict"] if wrapped else obj
    if not isinstance(state, dict):
        raise RuntimeError(f"{path}: not a state dict (a {type(state).__name__})")
    if any(str(k).startswith("module.") for k in state):
        state, wrapped = {str(k).removeprefix("module."): v for k, v in state.items()}, True
    return state, wrapped


def checkpoint_format(path: str, state: dict[str, torch.Tensor], wrapped: bool) -> str:
    """"openai", "open_clip" or "plain": the keys of OpenAI's and open_clip's CLIP state dicts are the
    same, so only these marks tell them apart (and with them the activation the weights need).

    OpenAI's: the TorchScript entries ``OPENAI_METADATA`` (``torch.jit.load(...).state_dict()``) or its
    fp16 conversion (projections in fp16, layer norms in fp32: ``clip.load`` on a GPU). open_clip's: a
    training checkpoint, or a file under open_clip's hub names. Anything else is "plain"."""
    if any(k in state for k in OPENAI_METADATA):
        return "openai"
    if wrapped or os.path.basename(path) in (HF_WEIGHTS_NAME, HF_SAFE_WEIGHTS_NAME):
        return "open_clip"
    proj, norm = state.get("text_projection"), state.get("ln_final.weight")
    if proj is not None and norm is not None and proj.dtype == torch.float16 and norm.dtype == torch.float32:
        return "openai"
    return "plain"


def _quick_gelu_tags(model: str) -> list[str]:
    """open_clip's tags of ``model`` whose weights were trained with QuickGELU (OpenAI's among them)."""
    tags = open_clip.list_pretrained_tags_by_model(model)
    return [t for t in tags if (open_clip.get_pretrained_cfg(model, t) or {}).get("quick_gelu")]


def _load_file(model: str, path: str) -> open_clip.CLIP:
    """A local state-dict checkpoint; OpenAI's weights are built with QuickGELU, as they were trained.

    The GELU model on OpenAI weights runs without error but its features are off (~2e-3 against the
    official code's), so a plain state dict of an architecture that has QuickGELU weights, loaded under
    a GELU model name, is refused rather than guessed."""
    state, wrapped = read_state_dict(path)
    fmt = checkpoint_format(path, state, wrapped)
    named_quick = bool((open_clip.get_model_config(model) or {}).get("quick_gelu"))
    quick_tags = [] if named_quick or fmt != "plain" else _quick_gelu_tags(model)
    if quick_tags:
        raise ValueError(
            f"{path} is a plain state dict for {model}, whose keys do not tell OpenAI's weights (trained "
            f"with QuickGELU, as were open_clip's tags {', '.join(quick_tags)}) from GELU ones. For OpenAI's "
            f"weights use encoder.model={model}-quickgelu; for GELU weights of an open_clip tag use "
            "encoder.pretrained=<tag> with encoder.cache_dir=<the folder holding its download>, or save them "
            "as open_clip's training checkpoints are ({'state_dict': ...})"
        )
    if fmt != "openai":
        try:
            return open_clip.create_model(model, pretrained=path)
        except Exception as err:
            raise RuntimeError(f"cannot load checkpoint {path!r} into {model}: {err}") from err
    clip = open_clip.create_model(model, pretrained=None, force_quick_gelu=True)
    weights = {k: v for k, v in state.items() if k not in OPENAI_METADATA}
    try:
        clip.load_state_dict(weights, strict=True)
    except RuntimeError as err:
        raise RuntimeError(f"cannot load OpenAI checkpoint {path!r} into {model} (QuickGELU): {err}") from err
    return clip


def load_open_clip(model: str, pretrained: str = "openai", cache_dir: str | None = None) -> open_clip.CLIP:
    """An open_clip CLIP from a tag, a local checkpoint file, or "none" (random init); fails at once.

    Local files: OpenAI's TorchScript archive or an OpenAI state dict (``checkpoint_format``) gets
    QuickGELU whatever ``model`` says; other files load into ``model`` as named (``_load_file``)."""
    if pretrained in (None, "", "none"):
        return open_clip.create_model(model, pretrained=None)
    if os.path.isfile(pretrained):
        if _is_torchscript(pretrained):  # OpenAI's own .pt: open_clip rebuilds it, QuickGELU included
            return open_clip.load_openai_model(pretrained, precision="fp32", device="cpu")
        return _load_file(model, pretrained)
    tag = open_clip.get_pretrained_cfg(model, pretrained)
    if not tag:
        raise ValueError(
            f"encoder.pretrained={pretrained!r} is neither a file nor a tag of {model} "
            f"(tags: {', '.join(open_clip.list_pretrained_tags_by_model(model))}); use none for random init"
        )
    online = os.environ.get("OTTER_ALLOW_DOWNLOAD") == "1"  # off these offline machines: may download
    try:
        with contextlib.nullcontext() if online else _hub_offline():
            return open_clip.create_model(
                model,
                pretrained=pretrained,
                cache_dir=cache_dir,
                force_quick_gelu=bool(tag.get("quick_gelu")),
            )
    except Exception as err:
        raise MissingWeightsError(NO_WEIGHTS_HELP.format(model=model, pretrained=pretrained)) from err


class MissingWeightsError(RuntimeError):
    """The encoder's weights cannot be had (offline, not cached, no such file)."""


def check_weights(enc_cfg: Any) -> None:
    """Fail now, without loading a model, if ``load_open_clip`` could not find the weights: a missing
    file, an unknown tag, or (offline) a tag that is not in the cache. Why: a run used to collect its
    demonstrations for minutes before failing on the encoder, behind the hub client's traceback."""
    kind, pretrained = cfg_get(enc_cfg, "kind", "open_clip"), cfg_get(enc_cfg, "pretrained", "openai")
    model, cache_dir = cfg_get(enc_cfg, "model"), cfg_get(enc_cfg, "cache_dir")
    if pretrained in (None, "", "none") or (kind == "embedded" and pretrained == "shipped"):
        return  # random init; the shipped weights are checked against their manifest when loaded
    if kind == "embedded" or os.path.sep in str(pretrained) or os.path.isfile(pretrained):
        if not os.path.isfile(pretrained):
            raise MissingWeightsError(f"encoder.pretrained={pretrained!r}: no such file")
        return
    tag = open_clip.get_pretrained_cfg(model, pretrained)
    if not tag:
        raise MissingWeightsError(
            f"encoder.pretrained={pretrained!r} is neither a file nor a tag of {model} "
            f"(tags: {', '.join(open_clip.list_pretrained_tags_by_model(model))}); use none for random init"
        )
    if os.environ.get("OTTER_ALLOW_DOWNLOAD") == "1":
        return  # may download when loaded
    from open_clip.pretrained import download_pretrained

    if not tag.get("hf_hub") and tag.get("url"):  # found by file name in the cache, never fetched here
        root = cache_dir or os.path.expanduser("~/.cache/clip")
        if os.path.isfile(os.path.join(root, os.path.basename(tag["url"]))):
            return
        raise MissingWeightsError(NO_WEIGHTS_HELP.format(model=model, pretrained=pretrained))
    try:
        with _hub_offline():
            download_pretrained(tag, cache_dir=cache_dir)  # offline: the cached file's path, or raises
    except Exception:
        raise MissingWeightsError(NO_WEIGHTS_HELP.format(model=model, pretrained=pretrained)) from None
