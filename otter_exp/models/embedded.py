"""The embedded encoder: an ``open_clip.CLIP`` pretrained on the synthetic corpus and shipped here.

Why it exists: no pretrained CLIP can be downloaded on the project's machines, yet OTTER needs a
frozen, language-aligned encoder. Its architectures are registered as open_clip model configs
(``otter-emb-tiny|small|base``) and its weights load through ``open_clip.create_model``, so the rest
of the project treats it exactly as any open_clip model. The tokenizer is word-level (see
``WordTokenizer``); EOT has the largest id so open_clip's argmax text pooling finds it.

``pretrained`` in the encoder config is ``shipped`` (the checksum-verified file in
``otter_exp/assets/weights``), ``none`` (random init, the untrained baseline) or a path to a
``.safetensors`` file written by ``python -m otter_exp.pretrain_encoder``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import torch
from torch import nn

from otter_exp.config import cfg_get
from otter_exp.runtime.integrity import file_digest

ASSETS = Path(__file__).resolve().parent.parent / "assets"
MODEL_CONFIG_DIR = ASSETS / "model_configs"
WEIGHTS_DIR = ASSETS / "weights"
MANIFEST = ASSETS / "weights.json"  # {model: {file, sha256, bytes, ...provenance}}
VOCAB = ASSETS / "vocab.json"
MODEL_NAMES = (
    "otter-emb-tiny", "otter-emb-small", "otter-emb-base", "otter-emb-small-128", "otter-emb-small-pos",
    "otter-emb-small-conv", "otter-emb-tiny-conv",
)
STEMS = MODEL_CONFIG_DIR / "stems.json"  # {model: {"channels": [...]}}: a conv stem instead of conv1

_WORD = re.compile(r"[a-z]+")


class WordTokenizer:
    """Callable ``list[str] -> LongTensor (B, context_length)``, open_clip's tokenizer contract.

    Text is lowercased and split into letter runs; unknown words map to ``<unk>`` (id 2). Ids: pad 0,
    SOT 1, EOT = vocab_size - 1 (the largest). Words beyond ``context_length - 2`` are dropped so
    that EOT always fits.
    """

    def __init__(self, vocab: list[str], context_length: int = 16):
        if len(vocab) < 4 or vocab[:3] != ["<pad>", "<sot>", "<unk>"] or vocab[-1] != "<eot>":
            raise ValueError("vocab must start with <pad>, <sot>, <unk> and end with <eot>")
        if context_length < 3:
            raise ValueError(f"context_length={context_length} leaves no room for words")
        self.vocab = list(vocab)
        self.index = {w: i for i, w in enumerate(self.vocab)}
        if len(self.index) != len(self.vocab):
            raise ValueError("vocab has duplicate words")
        self.context_length = context_length
        self.pad_id, self.sot_id, self.unk_id, self.eot_id = 0, 1, 2, len(self.vocab) - 1

    @property
    def vocab_size(self) -> int:
        return len(self.vocab)

    def words(self, text: str) -> list[str]:
        return _WORD.findall(text.lower())

    def encode(self, text: str) -> list[int]:
        ids = [self.index.get(w, self.unk_id) for w in self.words(text)]
        return [self.sot_id, *ids[: self.context_length - 2], self.eot_id]

    def __call__(self, texts: str | list[str], context_length: int | None = None) -> torch.Tensor:
        if isinstance(texts, str):
            texts = [texts]
        if context_length is not None and context_length != self.context_length:
            raise ValueError(
                f"tokenizer built for context_length={self.context_length}, got {context_length}"
            )
        out = torch.full((len(texts), self.context_length), self.pad_id, dtype=torch.long)  # (B, L)
        for i, t in enumerate(texts):
            ids = self.encode(t)
            out[i, : len(ids)] = torch.tensor(ids)
        return out

    def unknown_words(self, texts: list[str]) -> set[str]:
        return {w for t in texts for w in self.words(t) if w not in self.index}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps({"context_length": self.context_length, "vocab": self.vocab}))

    @classmethod
    def load(cls, path: str | Path = VOCAB) -> WordTokenizer:
        d = json.loads(Path(path).read_text())
        return cls(d["vocab"], d["context_length"])


def register_model_configs() -> None:
    """Make ``otter-emb-*`` known to open_clip (idempotent)."""
    import open_clip

    if not all(n in open_clip.list_models() for n in MODEL_NAMES):
        open_clip.add_model_config(MODEL_CONFIG_DIR)


class ConvStem(nn.Sequential):
    """Stride-2 3x3 convolutions down to the patch grid, then a 1x1 to the tower's width; it takes the
    place of the linear patch embedding (``visual.conv1``), input (B, 3, H, W) -> (B, width, H/p, W/p).

    Why: in the robot's primary camera an object spans about one 8-px patch, so a linear patch
    embedding sees the same object shifted by a few pixels as a different input and the tower learns
    its shape slowly (a linear probe names it 0.29 of the time; a small CNN on the pixels 0.55-0.64).
    Convolutions see the shape wherever it falls in the patch (early convolutions in ViTs: Xiao et
    al. 2021)."""

    def __init__(self, width: int, patch: int, channels: list[int] | tuple[int, ...]):
        if 2 ** len(channels) != patch:
            raise ValueError(f"a stem of {len(channels)} stride-2 convolutions gives patch "
                             f"{2 ** len(channels)}, not the model's {patch}")
        layers: list[nn.Module] = []
        c_in = 3
        for c in channels:
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GELU()]
            c_in = c
        layers.append(nn.Conv2d(c_in, width, 1))
        super().__init__(*layers)
        self.patch = patch

    def macs(self, image_size: int) -> int:
        """Multiply-accumulates of one image through the stem."""
        total, side = 0, image_size
        for m in self:
            if isinstance(m, nn.Conv2d):
                side = (side + 2 * m.padding[0] - m.kernel_size[0]) // m.stride[0] + 1
                total += side * side * m.out_channels * m.in_channels * m.kernel_size[0] * m.kernel_size[1]
        return total


def stem_spec(model: str) -> dict | None:
    """The conv stem of ``model`` from ``stems.json``, or None (a linear patch embedding)."""
    specs = json.loads(STEMS.read_text()) if STEMS.exists() else {}
    return specs.get(model)


def add_stem(clip, model: str):
    """Replace ``clip.visual.conv1`` by ``model``'s conv stem (in place, fresh weights) if it has one."""
    spec = stem_spec(model)
    if spec is not None:
        width, _, patch, _ = clip.visual.conv1.weight.shape
        clip.visual.conv1 = ConvStem(int(width), int(patch), spec["channels"])
    return clip


def regenerate_command(model: str) -> str:
    """The manifest's recorded chain of commands for ``model`` (pretrain/weights.lineage), else the size
    named after it."""
    recorded = read_manifest().get(model, {}).get("regenerate")
    size = model.removeprefix("otter-emb-")
    return recorded or f"python -m otter_exp.pretrain_encoder size={size}"


def read_manifest() -> dict[str, Any]:
    return json.loads(MANIFEST.read_text()) if MANIFEST.exists() else {}


def shipped_weights(model: str) -> Path:
    """Path of the shipped safetensors of ``model`` after its sha256 matches the manifest.

    Raises FileNotFoundError / ValueError naming the command that regenerates the file.
    """
    fix = f"regenerate it with `{regenerate_command(model)}` (or restore it with git)"
    entry = read_manifest().get(model)
    if entry is None:
        raise FileNotFoundError(f"no shipped weights recorded for {model!r} in {MANIFEST}; {fix}")
    path = ASSETS / entry["file"]
    if not path.is_file():
        raise FileNotFoundError(f"shipped weights {path} are missing; {fix}")
    digest = file_digest(path, "sha256")
    if digest != entry["sha256"]:
        raise ValueError(
            f"shipped weights {path} are corrupt: sha256 {digest[:16]}... != recorded "
            f"{entry['sha256'][:16]}... in {MANIFEST.name}; {fix}"
        )
    return path



def create_embedded(model: str, pretrained: str = "shipped"):
    """``open_clip.CLIP`` for ``model``; ``pretrained`` is shipped | none | a safetensors path."""
    import open_clip

    if model not in MODEL_NAMES:
        raise ValueError(f"unknown embedded model {model!r}; known: {', '.join(MODEL_NAMES)}")
    register_model_configs()
    if pretrained == "shipped":
        path: str | None = str(shipped_weights(model))
    elif pretrained in ("none", "", None):
        path = None
    else:
        if not Path(pretrained).is_file():
            raise FileNotFoundError(
                f"weights file {pretrained} not found; {regenerate_command(model)} writes one"
            )
        path = str(pretrained)
    if stem_spec(model) is None:
        clip = open_clip.create_model(model, pretrained=path)
    else:  # the stem's tensors exist only after it is in place
        clip = add_stem(open_clip.create_model(model, pretrained=None), model)
        if path is not None:
            open_clip.load_checkpoint(clip, path)
    clip.eval()
    return clip


def create_resized(model: str, source: str):
    """``model`` initialised from another embedded model's shipped weights (``source``, same widths),
    its grid of position embeddings interpolated to ``model``'s grid (open_clip's resize_pos_embed);
    where only one of the two has a conv stem, the patch embedding alone starts fresh.

    Why: a larger-image encoder (or one with a new stem) fine-tuned from the shipped 96-px one keeps
    what that one learned instead of starting from scratch on a 2-core budget."""
    import open_clip
    from safetensors.torch import load_file

    if source not in MODEL_NAMES:
        known = ", ".join(MODEL_NAMES)
        raise ValueError(f"unknown embedded model {source!r} to initialise {model} from; known: {known}")
    clip = create_embedded(model, "none")
    state = {k: v.float() for k, v in load_file(str(shipped_weights(source))).items()}  # fp16 on disk
    open_clip.model.resize_pos_embed(state, clip)  # (1 + g*g, W) -> (1 + G*G, W), in place
    own = clip.state_dict()
    if (stem_spec(model) is None) != (stem_spec(source) is None):  # the patch embeddings differ
        state = {k: v for k, v in state.items() if not k.startswith("visual.conv1.")}
        state.update({k: v for k, v in own.items() if k.startswith("visual.conv1.")})
    bad = [k for k, v in state.items() if k not in own or own[k].shape != v.shape]
    if bad or len(state) != len(own):
        raise ValueError(f"{source} cannot initialise {model}: mismatched tensors {bad[:5]}")
    clip.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()})
    return clip


def load_embedded(enc_cfg: Any):
    """``enc_cfg`` (EncoderConfig or dict, kind=embedded) -> (open_clip.CLIP in eval mode, WordTokenizer)."""
    model = cfg_get(enc_cfg, "model")
    clip = create_embedded(model, str(cfg_get(enc_cfg, "pretrained", "shipped")))
    tokenizer = WordTokenizer.load(VOCAB)
    if tokenizer.vocab_size != clip.vocab_size or tokenizer.context_length != clip.context_length:
        raise ValueError(
            f"{VOCAB.name} (vocab {tokenizer.vocab_size}, context {tokenizer.context_length}) does not match "
            f"{model} (vocab {clip.vocab_size}, context {clip.context_length})"
        )
    size = clip.visual.image_size
    size = size[0] if isinstance(size, (tuple, list)) else size
    want = cfg_get(enc_cfg, "image_size")
    if want is not None and int(want) != int(size):
        raise ValueError(f"encoder.image_size={want} but {model} was built for {size} px images")
    return clip, tokenizer
