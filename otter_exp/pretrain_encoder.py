"""Hydra entry: ``python -m otter_exp.pretrain_encoder [size=tiny|small|base] [overrides]``.

Renders the corpus if it is missing, trains the encoder, writes fp16 safetensors, ships them into
otter_exp/assets (with sha256, settings and corpus seed in weights.json) and writes the metrics.
This one command regenerates any shipped encoder.
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf


@hydra.main(version_base="1.3", config_path="../conf/pretrain", config_name="config")
def main(cfg: DictConfig) -> None:
    from otter_exp.pretrain.corpus import CORPUS_VERSION, generate, world_hash
    from otter_exp.pretrain.data import Corpus
    from otter_exp.pretrain.evaluate import evaluate, write_metrics
    from otter_exp.pretrain.train import TrainSettings, train
    from otter_exp.pretrain.weights import lineage, save_fp16, ship

    c = cfg.corpus
    meta_path = Path(c.path) / "meta.json"
    old = json.loads(meta_path.read_text()) if meta_path.exists() else None
    stale = old is not None and old.get("world_hash") != world_hash()
    if stale:  # the world renders differently now: the encoder must learn from what the robot sees
        print(f"{c.path} was rendered from another version of the world's scene; rendering it again")
    elif old is not None and old.get("corpus_version", 1) < CORPUS_VERSION:
        stale = True  # version 2 segments containers, drawer and gripper; 3 colours containers like objects
        print(
            f"{c.path} is corpus version {old.get('corpus_version', 1)} (current {CORPUS_VERSION}: "
            "containers segmented and in the world's colours, object colours included); rendering it again"
        )
    if stale or not (Path(c.path) / "scenes.jsonl").exists():
        generate(c.path, c.n, "train", seed=c.seed, size=c.image_size, workers=c.workers)
    corpus = Corpus(c.path)
    meta = json.loads((Path(c.path) / "meta.json").read_text())
    z = cfg.size
    settings = TrainSettings(
        model=z.model,
        steps=z.steps,
        batch_size=z.batch_size,
        lr=z.lr,
        weight_decay=z.weight_decay,
        max_minutes=z.max_minutes,
        **OmegaConf.to_container(cfg.train, resolve=True),  # plain lists: the manifest is JSON
    )
    run = Path(cfg.run_dir)
    weights = run / f"{z.model}.safetensors"
    if cfg.reship:  # a finished run whose shipping or evaluation failed: no retraining
        done = json.loads((run / "summary.json").read_text())
        summary, corpus_info = done["train"], done["corpus"]
        if summary["steps_planned"] != z.steps or not weights.is_file():
            raise ValueError(f"{run} holds no finished run of these settings ({z.steps} steps)")
    else:
        run.mkdir(parents=True, exist_ok=True)
        (run / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
        model, summary = train(corpus, settings, log_path=run / "train_log.csv")
        weights = save_fp16(model, weights)
        keys = ("n", "seed", "image_size", "held_out_combos", "images_per_second", "world_hash")
        corpus_info = {k: meta.get(k, "unrecorded") for k in keys}
        (run / "summary.json").write_text(json.dumps({"train": summary, "corpus": corpus_info}, indent=1))
    print(json.dumps(summary))
    if cfg.ship:
        settings_d = {k: getattr(settings, k) for k in settings.__dataclass_fields__}
        command = f"python -m otter_exp.pretrain_encoder size={z.name}"
        ship(
            weights,
            z.model,
            {
                "train_settings": settings_d,
                "train_summary": summary,
                "corpus": corpus_info,
                "command": command,
                **lineage(z.get("init"), command, model=z.model),
            },
        )
    if cfg.evaluate:
        m = evaluate(z.model, "shipped" if cfg.ship else str(weights), cfg.eval_root)
        m["train_summary"] = summary
        out = write_metrics(m, None if cfg.ship else run / "metrics")
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
