"""Dataclass schemas for every config group, registered in Hydra's ConfigStore.

Each group's YAML files extend their schema (``defaults: [/schema/<group>@_here_: base]``), so a
typo'd key, a wrong type or a value outside an enumeration fails when the config is composed, before any
work starts. Enumerations are ``Choice`` enums: str-valued, so that library code compares them with plain
strings (``cfg.ablation.fusion == "otter"``) and they print, hash and serialise as their values. Library
code receives these plain objects (or DictConfigs of them) and never asks Hydra for global state.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from enum import Enum
from pathlib import Path
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf, open_dict


def cfg_get(cfg: Any, key: str, default: Any = None) -> Any:
    """A field of a dataclass, DictConfig or plain dict config alike (``default`` when absent or when
    ``cfg`` is None): the one accessor of library code that takes any of these."""
    if isinstance(cfg, Mapping):
        return cfg.get(key, default)
    return getattr(cfg, key, default)


class Choice(str, Enum):
    """An enumeration of a config key: a str whose str() and format() are its value on every Python."""

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)


class Stage(Choice):
    collect = "collect"
    cache = "cache"
    train = "train"
    eval = "eval"
    all = "all"
    summary = "summary"


class Precision(Choice):
    fp32 = "fp32"
    bf16 = "bf16"


class EncoderKind(Choice):
    open_clip = "open_clip"
    embedded = "embedded"
    scratch_vit = "scratch_vit"


class Readout(Choice):
    attn = "attn"
    value = "value"
    out = "out"


# Member names that are not identifiers: the functional form (Hydra matches a value by member name).
PosEmbed = Choice("PosEmbed", [("2d", "2d"), ("1d", "1d")], module=__name__)


class TimeEmbed(Choice):
    absolute = "absolute"
    rope = "rope"


class Ensemble(Choice):
    exp = "exp"
    uniform = "uniform"
    none = "none"


class Fusion(Choice):
    otter = "otter"  # Eq. 4: text-aware extraction
    dfp = "dfp"  # text and vision pooled separately (DFP-OTTER)
    dfp_cls = "dfp_cls"  # CLIP's CLS token
    xattn = "xattn"  # learned cross-attention


class Vision(Choice):
    clip = "clip"
    scratch_vit = "scratch_vit"


class StepInput(Choice):
    vision = "vision"
    oracle_state = "oracle_state"


class VideoFormat(Choice):
    gif = "gif"
    mp4 = "mp4"


@dataclass
class EncoderConfig:
    name: str = MISSING  # option name, e.g. "vitl14" or "emb_small"
    kind: EncoderKind = EncoderKind.open_clip
    model: str = MISSING  # open_clip architecture name, e.g. "ViT-L-14"
    # open_clip pretrained tag ("openai"), a local checkpoint path, or "none" (random init).
    pretrained: str = "openai"
    cache_dir: Optional[str] = None  # offline cache folder for open_clip / HF weights
    readout: Readout = Readout.attn  # which last-block feature is f_v
    image_size: int = 224
    text_tokens: int = 15  # K: per-token text features kept
    feature_dim: int = 768  # width of f_v / f_l after projection (documentation and checks)


@dataclass
class PolicyConfig:
    name: str = MISSING
    n_layers: int = 4
    n_heads: int = 8
    mlp_dim: int = 512
    dropout: float = 0.0
    context: int = 12  # T: steps of history
    horizon: int = 12  # H: actions predicted per step
    # pooling (shared by the vision and text poolers)
    pool_readouts: int = 4
    pool_heads: int = 8
    pool_blocks: int = 2
    pool_mlp: int = 512
    vision_pool_width: int = 64  # per readout: 4 x 64 = 256 per camera
    text_pool_width: int = 32  # per readout: 4 x 32 = 128
    proprio_width: int = 64
    pos_embed: PosEmbed = PosEmbed["2d"]  # sin-cos patch embedding in Eq. 4
    pos_base: float = 10000.0  # slowest sin-cos frequency 1/pos_base rad per patch (MAE's table)
    pos_scale: float = 1.0  # multiplies the table (row norm sqrt(D/2) against unit-norm patches)
    # time in the causal transformer: absolute sin-cos added to the tokens, or rotary (queries and keys
    # rotated; the closed loop's KV cache then survives window slides: models/transformer.py)
    time_embed: TimeEmbed = TimeEmbed.absolute
    tau_init: float = 0.07  # initial temperature; parametrised as logit scale, clipped at 100
    # execution
    exec_horizon: int = 8  # receding horizon: actions executed per inference (with ensembling)
    ensemble: Ensemble = Ensemble.exp
    ensemble_k: float = 0.01  # exp weights w_i = exp(-k * i), i = 0 oldest prediction


@dataclass
class AblationConfig:
    name: str = "otter"  # the full model; every other option removes or swaps one component
    fusion: Fusion = Fusion.otter
    use_fe: bool = True  # proprio embedding f_e
    use_fl: bool = True  # pooled text token f'_l
    vision: Vision = Vision.clip  # scratch_vit: no_clip_vision
    finetune_encoder: bool = False  # finetune_clip
    # What the step token is made of besides f'_l and f_e: "vision" (the camera tokens) or
    # "oracle_state" (the env's privileged object and container state, envs.state): the upper bound
    # that tells perception failures from control failures.
    step_input: StepInput = StepInput.vision


@dataclass
class SuiteMix:
    suite: str = MISSING
    episodes: int = MISSING


@dataclass
class DataConfig:
    name: str = MISSING
    # An existing dataset directory to use instead of collecting (the task data only); it must match
    # this config (data.dataset.DatasetMismatchError names the fields that differ).
    path: Optional[str] = None
    mixture: list[SuiteMix] = field(default_factory=list)
    seed: int = 0
    cameras: list[str] = field(default_factory=lambda: ["primary", "wrist"])
    include_unseen: bool = False  # robot-unseen attributes stay out unless this says otherwise
    embodiment: str = "default"
    max_steps: Optional[int] = None  # demo time limit; None: tasks.max_steps (data.collect.demo_max_steps)
    # Object distractors per demo scene, (lo, hi); None: each task's own range (2-3). [0, 0] gives scenes
    # with the target and the containers only: visual grounding made trivial, a diagnostic setting.
    distractors: Optional[list[int]] = None
    # Steps the expert keeps acting (and is recorded) after the scorer reports success: the release
    # hold and retreat. 0 ends a demo at the success frame, so the release is almost never supervised.
    post_success_steps: int = 10
    # DART noise (metres): scale of the per-episode perturbation of the executed expert actions
    # (data.expert_rollout.DartNoise); the labels stay the expert's corrections. 0: clean demos.
    dart_noise: float = 0.0
    # [lo, hi] gripper heights (m) over which the DART offset fades out (gone below lo); None: the
    # expert's band, 5-9 cm (DartNoise.FADE_LO/HI), which keeps the final descent unperturbed.
    dart_fade: Optional[list[float]] = None


@dataclass
class TasksConfig:
    name: str = MISSING
    train_suites: list[str] = field(default_factory=list)  # evaluated as split "train"
    unseen_suites: list[str] = field(default_factory=list)  # evaluated as split "unseen"
    max_steps: int = 200  # time limit per episode
    distractors: list[int] = field(default_factory=lambda: [2, 3])
    control_hz: float = 10.0


class ChunkPad(Choice):
    pad = "pad"
    mask = "mask"


@dataclass
class TrainConfig:
    name: str = MISSING
    steps: int = 2000
    batch_size: int = 64
    lr: float = 3e-4
    warmup_steps: int = 100
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    cache_views: int = 2  # K augmented views per frame in the feature cache
    # What the frozen encoder computes the feature cache in: fp32, bf16 (autocast), or auto (bf16 where
    # the device has it in hardware: CUDA, AVX512-BF16 / AMX CPUs; else fp32). None: fp32, the runs
    # made before the setting existed (rundir.UNSET_OPTIONAL_KEYS).
    cache_precision: Optional[str] = None
    augment: bool = True
    crop_ratio: list[float] = field(default_factory=lambda: [0.9, 1.1])
    crop_scale: list[float] = field(default_factory=lambda: [0.8, 1.0])  # area fraction (not in the paper)
    brightness: float = 0.2
    contrast: list[float] = field(default_factory=lambda: [0.8, 1.2])
    saturation: list[float] = field(default_factory=lambda: [0.8, 1.2])
    hue: float = 0.1
    log_every: int = 50
    ckpt_every: int = 500
    # Chunk targets past an episode's last frame: "pad" repeats the last target and supervises it
    # ("stay there"), "mask" leaves them out of the loss (data.windows.WindowSampler).
    chunk_pad: ChunkPad = ChunkPad.pad
    # OTTER-OXE analog: with a root `pretrain_data` (a data option, `data@pretrain_data=pretrain`), train
    # on it first for pretrain_steps (default: `steps`), then finetune on `data`.
    pretrain_steps: Optional[int] = None
    # Episodes of the pretrain_data mixture, split over its entries in proportion (None: as the option
    # says). The CPU budget sets it, so that OTTER-Pre's 1000-demo mixture fits 2 cores.
    pretrain_episodes: Optional[int] = None
    # Initialise the policy from a checkpoint directory or a run directory's latest checkpoint (its
    # architecture must match); not together with pretrain_data.
    init_from: Optional[str] = None


@dataclass
class EvalConfig:
    name: str = MISSING
    episodes_per_task: int = 10
    num_envs: int = 8  # envs of TorchRL's threaded pool the evaluator steps at once (envpool.py)
    videos_per_task: int = 1
    video_format: VideoFormat = VideoFormat.gif
    # Execution overrides (None: the policy config's exec_horizon / ensemble / ensemble_k). They act at
    # inference only, so an evaluation sweeps them on the same trained weights; they enter the
    # evaluation's key (its folder) only when set.
    exec_horizon: Optional[int] = None
    ensemble: Optional[Ensemble] = None
    ensemble_k: Optional[float] = None


@dataclass
class OtterConfig:
    encoder: EncoderConfig = MISSING
    policy: PolicyConfig = MISSING
    ablation: AblationConfig = MISSING
    data: DataConfig = MISSING
    tasks: TasksConfig = MISSING
    train: TrainConfig = MISSING
    eval: EvalConfig = MISSING
    # The pretraining mixture of OTTER-Pre: a data option composed into this node (the defaults list's
    # `data@pretrain_data`, null by default; variant=otter_pre selects `pretrain`).
    pretrain_data: Optional[DataConfig] = None
    variant: Optional[str] = None  # the table row (conf/variant sets it with its components); labels only
    stage: Stage = Stage.all
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    precision: Precision = Precision.fp32  # bf16: autocast in training, bf16 encoder + transformer in eval
    # CPU cores of the collection processes and of the cache's and training's torch threads; 0: auto
    # (OTTER_THREADS / OMP_NUM_THREADS if set, else the machine's cores; runtime/cores.py). Not in the
    # run's identity: it changes the speed, not the result.
    workers: int = 0
    out_root: str = "runs"
    out_dir: Optional[str] = None  # default: <out_root>/<run name>-<config hash>
    data_root: str = "data_cache"  # shared datasets and feature caches, reused across runs


STAGES = tuple(s.value for s in Stage)

GROUPS: dict[str, type] = {
    "encoder": EncoderConfig,
    "policy": PolicyConfig,
    "ablation": AblationConfig,
    "data": DataConfig,
    "tasks": TasksConfig,
    "train": TrainConfig,
    "eval": EvalConfig,
}


CONF_DIR = Path(__file__).resolve().parents[1] / "conf"  # the app's config_path (otter_exp/__main__.py)


def compose(overrides: list[str] | tuple[str, ...] = (), *, check: bool = False,
            return_hydra_config: bool = False) -> Any:
    """The root config composed from ``overrides`` exactly as ``python -m otter_exp`` composes it: the
    one composition for tools outside the Hydra app (tests, benchmarks, analysis); not for use inside
    a running Hydra app, which holds Hydra's global state. ``check`` also runs ``validate`` (the app
    does so in ``pipeline.run``); tests leave it off to compose configs that validate must refuse."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    register_configs()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = hydra_compose("config", overrides=list(overrides), return_hydra_config=return_hydra_config)
    if check:
        validate(cfg)
    return cfg


def register_configs() -> None:
    """Register the root schema and one ``schema/<group>`` node per group.

    The schemas live outside the groups so that they do not show up as selectable options.
    """
    cs = ConfigStore.instance()
    cs.store(name="otter_schema", node=OtterConfig)
    for group, schema in GROUPS.items():
        cs.store(group=f"schema/{group}", name="base", node=schema)


def fill_defaults(cfg: Any) -> Any:
    """A saved run config with the schema defaults of keys added since it was written (in place).

    Why: a run trained before a new option existed (say ``policy.pos_scale``) must still load; its
    config.yaml has no such key, and the default is what that run computed with."""
    for group, schema in GROUPS.items():
        node = cfg.get(group)
        if node is None:
            continue
        defaults = OmegaConf.to_container(OmegaConf.structured(schema), enum_to_str=True)
        with open_dict(node):
            for key, value in defaults.items():
                if key not in node and value != "???":
                    node[key] = value
    return cfg


def load_run_config(run_dir: str | Path) -> Any:
    """A run directory's saved config.yaml with the defaults of keys added since (fill_defaults); a
    missing or damaged file is a FileNotFoundError / ValueError naming it and the fix."""
    import yaml

    path = Path(run_dir) / "config.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir} holds no config.yaml: not a run directory")
    try:
        return fill_defaults(OmegaConf.load(path))
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        reason = " ".join(str(e).split())  # the parser's message on one line
        raise ValueError(f"{path} is damaged (not valid YAML: {reason}); rerun the run's command, which "
                         "rewrites it, or restore it from the run's Hydra output folder") from e


def validate(cfg: Any) -> None:
    """Checks a schema cannot express: keys forced in with ``+``, the device, cross-group rules.
    (Enumerations are Choice fields: Hydra refuses a value outside them when it composes.)"""
    nodes = dict(GROUPS)
    if cfg.get("pretrain_data") is not None:
        nodes["pretrain_data"] = DataConfig
    for group, schema in nodes.items():
        known = {f.name for f in fields(schema)}
        unknown = sorted(set(cfg[group].keys()) - known)
        if unknown:
            raise ValueError(f"{group}: unknown keys {unknown}; known keys: {', '.join(sorted(known))}")
    if not (cfg.device == "auto" or cfg.device == "cpu" or str(cfg.device).startswith("cuda")):
        raise ValueError(f"device={cfg.device!r}: use auto, cpu, cuda or cuda:N")
    p = cfg.policy
    if not 1 <= p.exec_horizon <= p.horizon:
        raise ValueError(f"policy.exec_horizon={p.exec_horizon} must lie in [1, horizon={p.horizon}]")
    if p.context < 1 or p.horizon < 1:
        raise ValueError("policy.context and policy.horizon must be >= 1")
    if not cfg.data.cameras:
        raise ValueError("data.cameras must name at least one camera")
    if cfg.get("pretrain_data") is not None and cfg.train.get("init_from"):
        raise ValueError("pretrain_data and train.init_from both initialise the policy; use one")
    a = cfg.ablation
    if a.step_input == "oracle_state" and (a.vision != "clip" or a.finetune_encoder):
        raise ValueError("ablation.step_input=oracle_state reads no images: it cannot train an encoder "
                         f"(ablation.vision={a.vision}, ablation.finetune_encoder={a.finetune_encoder})")
