"""Dataclass schemas for every config group, registered in Hydra's ConfigStore.

Each group's YAML files extend their schema (``defaults: [/schema/<group>@_here_: base]``), so a
typo'd key or a wrong type fails when the config is composed, before any work starts. Library code receives
these plain objects (or DictConfigs of them) and never asks Hydra for global state.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING


@dataclass
class EncoderConfig:
    name: str = MISSING  # option name, e.g. "vitl14" or "emb_small"
    kind: str = "open_clip"  # open_clip | embedded | scratch_vit
    model: str = MISSING  # open_clip architecture name, e.g. "ViT-L-14"
    # open_clip pretrained tag ("openai"), a local checkpoint path, or "none" (random init).
    pretrained: str = "openai"
    cache_dir: Optional[str] = None  # offline cache folder for open_clip / HF weights
    readout: str = "attn"  # attn | value | out: which last-block feature is f_v
    image_size: int = 224
    text_tokens: int = 15  # K: per-token text features kept
    feature_dim: int = 768  # width of f_v / f_l after projection (documentation and checks)
    gflops_per_image: Optional[float] = None  # filled in by models.flops when known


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
    pos_embed: str = "2d"  # 2d | 1d sin-cos patch embedding in Eq. 4
    tau_init: float = 0.07  # initial temperature; parametrised as logit scale, clipped at 100
    # execution
    exec_horizon: int = 8  # receding horizon: actions executed per inference (with ensembling)
    ensemble: str = "exp"  # exp | uniform | none
    ensemble_k: float = 0.01  # exp weights w_i = exp(-k * i), i = 0 oldest prediction


@dataclass
class AblationConfig:
    name: str = "none"
    fusion: str = "otter"  # otter | dfp | dfp_cls | xattn
    use_fe: bool = True  # proprio embedding f_e
    use_fl: bool = True  # pooled text token f'_l
    vision: str = "clip"  # clip | scratch_vit (no_clip_vision)
    finetune_encoder: bool = False  # finetune_clip
    # What the step token is made of besides f'_l and f_e: "vision" (the camera tokens) or
    # "oracle_state" (the env's privileged object and container state, envs.state): the upper bound
    # that tells perception failures from control failures.
    step_input: str = "vision"


@dataclass
class SuiteMix:
    suite: str = MISSING
    episodes: int = MISSING


@dataclass
class DataConfig:
    name: str = MISSING
    mixture: list[SuiteMix] = field(default_factory=list)
    seed: int = 0
    cameras: list[str] = field(default_factory=lambda: ["primary", "wrist"])
    include_unseen: bool = False  # robot-unseen attributes stay out unless this says otherwise
    embodiment: str = "default"
    max_steps: Optional[int] = None  # demo time limit; None: tasks.max_steps (data.collect.demo_max_steps)
    # Object distractors per demo scene, (lo, hi); None: each task's own range (2-3). [0, 0] gives scenes
    # with the target and the containers only: visual grounding made trivial, a diagnostic setting.
    distractors: Optional[list[int]] = None


@dataclass
class TasksConfig:
    name: str = MISSING
    train_suites: list[str] = field(default_factory=list)  # evaluated as split "train"
    unseen_suites: list[str] = field(default_factory=list)  # evaluated as split "unseen"
    max_steps: int = 200  # time limit per episode
    distractors: list[int] = field(default_factory=lambda: [2, 3])
    control_hz: float = 10.0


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
    augment: bool = True
    crop_ratio: list[float] = field(default_factory=lambda: [0.9, 1.1])
    crop_scale: list[float] = field(default_factory=lambda: [0.8, 1.0])  # area fraction (not in the paper)
    brightness: float = 0.2
    contrast: list[float] = field(default_factory=lambda: [0.8, 1.2])
    saturation: list[float] = field(default_factory=lambda: [0.8, 1.2])
    hue: float = 0.1
    log_every: int = 50
    ckpt_every: int = 500
    num_workers: int = 0
    # OTTER-OXE analog: first train on this data option (e.g. "pretrain"), then finetune on `data`.
    pretrain_data: Optional[str] = None
    pretrain_steps: Optional[int] = None  # default: the same number of steps as `steps`
    # Episodes of the pretrain_data mixture, split over its entries in proportion (None: as the option
    # says). The CPU budget sets it, so that OTTER-Pre's 1000-demo mixture fits 2 cores.
    pretrain_episodes: Optional[int] = None


@dataclass
class EvalConfig:
    name: str = MISSING
    episodes_per_task: int = 10
    num_envs: int = 8
    parallel: bool = False  # SerialEnv by default: Mesa already uses both cores
    # env groups, each stepped by its own thread while the policy acts for another (1: one batch, in
    # turn with the policy). 8 envs on 2 cores: 57-65% of raw physics+render with 1, 78-85% with 2.
    groups: int = 2
    videos_per_task: int = 1
    video_format: str = "gif"


@dataclass
class OtterConfig:
    encoder: EncoderConfig = MISSING
    policy: PolicyConfig = MISSING
    ablation: AblationConfig = MISSING
    data: DataConfig = MISSING
    tasks: TasksConfig = MISSING
    train: TrainConfig = MISSING
    eval: EvalConfig = MISSING
    variant: Optional[str] = None  # the table row a sweep assigns (conf/variant); labels only
    stage: str = "all"  # collect | cache | train | eval | all | summary
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    precision: str = "fp32"  # fp32 | bf16: autocast in training, bf16 encoder + transformer in evaluation
    out_root: str = "runs"
    out_dir: Optional[str] = None  # default: <out_root>/<run name>-<config hash>
    data_root: str = "data_cache"  # shared datasets and feature caches, reused across runs
    extra: dict[str, Any] = field(default_factory=dict)


STAGES = ("collect", "cache", "train", "eval", "all", "summary")

GROUPS: dict[str, type] = {
    "encoder": EncoderConfig,
    "policy": PolicyConfig,
    "ablation": AblationConfig,
    "data": DataConfig,
    "tasks": TasksConfig,
    "train": TrainConfig,
    "eval": EvalConfig,
}


def register_configs() -> None:
    """Register the root schema and one ``schema/<group>`` node per group.

    The schemas live outside the groups so that they do not show up as selectable options.
    """
    cs = ConfigStore.instance()
    cs.store(name="otter_schema", node=OtterConfig)
    for group, schema in GROUPS.items():
        cs.store(group=f"schema/{group}", name="base", node=schema)


def validate(cfg: Any) -> None:
    """Checks a schema cannot express: keys forced in with ``+``, enumerations, cross-group rules."""
    for group, schema in GROUPS.items():
        known = {f.name for f in fields(schema)}
        unknown = sorted(set(cfg[group].keys()) - known)
        if unknown:
            raise ValueError(f"{group}: unknown keys {unknown}; known keys: {', '.join(sorted(known))}")
    choices = {
        ("stage",): STAGES,
        ("precision",): ("fp32", "bf16"),
        ("encoder", "kind"): ("open_clip", "embedded", "scratch_vit"),
        ("encoder", "readout"): ("attn", "value", "out"),
        ("policy", "pos_embed"): ("2d", "1d"),
        ("policy", "ensemble"): ("exp", "uniform", "none"),
        ("ablation", "fusion"): ("otter", "dfp", "dfp_cls", "xattn"),
        ("ablation", "vision"): ("clip", "scratch_vit"),
        ("ablation", "step_input"): ("vision", "oracle_state"),
        ("eval", "video_format"): ("gif", "mp4"),
    }
    for path, allowed in choices.items():
        node = cfg
        for key in path:
            node = node[key]
        if node not in allowed:
            raise ValueError(f"{'.'.join(path)}={node!r} is not one of {', '.join(allowed)}")
    if not (cfg.device == "auto" or cfg.device == "cpu" or str(cfg.device).startswith("cuda")):
        raise ValueError(f"device={cfg.device!r}: use auto, cpu, cuda or cuda:N")
    p = cfg.policy
    if not 1 <= p.exec_horizon <= p.horizon:
        raise ValueError(f"policy.exec_horizon={p.exec_horizon} must lie in [1, horizon={p.horizon}]")
    if p.context < 1 or p.horizon < 1:
        raise ValueError("policy.context and policy.horizon must be >= 1")
    if not cfg.data.cameras:
        raise ValueError("data.cameras must name at least one camera")
    a = cfg.ablation
    if a.step_input == "oracle_state" and (a.vision != "clip" or a.finetune_encoder):
        raise ValueError("ablation.step_input=oracle_state reads no images: it cannot train an encoder "
                         f"(ablation.vision={a.vision!r}, ablation.finetune_encoder={a.finetune_encoder})")
