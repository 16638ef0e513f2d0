"""Weights made from another run's weights record how to remake them from nothing, and the loader's
error for a missing shipped file prints that chain instead of a command that makes other weights."""

import json

import pytest
import yaml

from otter_exp.models import embedded
from otter_exp.pretrain.weights import lineage

CMD = "python -m otter_exp.pretrain_encoder"


def fake_run(root, name, init, images):
    """A finished pretraining run folder as pretrain_encoder leaves it: config, summary, weights."""
    run = root / name
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(yaml.safe_dump({"size": {"name": name, "init": init}}))
    (run / "summary.json").write_text(json.dumps({"train": {"images_seen": images, "minutes": 1.0}}))
    (run / "w.safetensors").write_bytes(name.encode())
    return run / "w.safetensors"


def test_a_chain_of_runs_is_recorded_oldest_first(tmp_path):
    first = fake_run(tmp_path, "scratch", "none", 100)
    second = fake_run(tmp_path, "shape", str(first), 50)
    got = lineage(str(second), f"{CMD} size=long")
    assert got["regenerate"] == (
        f"{CMD} size=scratch ship=false && {CMD} size=shape ship=false && {CMD} size=long"
    )
    assert got["continued_from"]["command"] == f"{CMD} size=shape ship=false"
    assert got["continued_from"]["images_seen"] == 50
    assert got["continued_from"]["continued_from"]["images_seen"] == 100
    assert len(got["continued_from"]["sha256"]) == 64


def test_a_run_whose_init_file_is_gone_keeps_the_chain_the_manifest_recorded(tmp_path, monkeypatch):
    """A run folder survives but the weights it started from were lost (a wiped data cache): the shipped
    chain that recorded that earlier run still gives its ancestry."""
    from otter_exp.pretrain import weights

    older = {"sha256": "a" * 64, "command": f"{CMD} size=scratch ship=false", "images_seen": 7,
             "minutes": 1.0}
    gone = {"sha256": "b" * 64, "command": f"{CMD} size=words2 ship=false", "images_seen": 9, "minutes": 2.0,
            "continued_from": older}
    (tmp_path / "weights.json").write_text(json.dumps({"otter-emb-x": {"continued_from": gone}}))
    monkeypatch.setattr(weights, "MANIFEST", tmp_path / "weights.json")
    third = fake_run(tmp_path / "runs", "words3", str(tmp_path / "runs" / "words2" / "w.safetensors"), 11)
    got = lineage(str(third), f"{CMD} size=words4")
    assert got["regenerate"] == (f"{CMD} size=scratch ship=false && {CMD} size=words2 ship=false && "
                                 f"{CMD} size=words3 ship=false && {CMD} size=words4")
    assert got["continued_from"]["images_seen"] == 11
    assert got["continued_from"]["continued_from"] == gone
    # the earlier weights survive without their run folder: found in the chain by checksum
    (tmp_path / "runs" / "words2").mkdir()
    (tmp_path / "runs" / "words2" / "w.safetensors").write_bytes(b"words2")
    gone["sha256"] = weights.file_digest(tmp_path / "runs" / "words2" / "w.safetensors", "sha256")
    gone["command"] = f"{CMD} size=renamed ship=false"  # so that only the checksum can match
    (tmp_path / "weights.json").write_text(json.dumps({"otter-emb-x": {"continued_from": gone}}))
    assert lineage(str(third), f"{CMD} size=words4")["regenerate"] == (
        f"{CMD} size=scratch ship=false && {CMD} size=renamed ship=false && {CMD} size=words3 ship=false && "
        f"{CMD} size=words4")
    (tmp_path / "runs" / "words2" / "w.safetensors").unlink()
    # nothing recorded under that name: the chain starts at the run that still exists
    (tmp_path / "weights.json").write_text(json.dumps({}))
    assert lineage(str(third), f"{CMD} size=words4")["regenerate"] == (
        f"{CMD} size=words3 ship=false && {CMD} size=words4")


def test_a_lost_init_file_of_a_shipped_run_takes_that_models_chain(tmp_path, monkeypatch):
    """size=hues continues from the run folder of size=words4, the shipped model; on a fresh clone that
    folder is gone, and the shipped entry (the manifest's top level, not a link) holds the chain."""
    from otter_exp.pretrain import weights

    entry = {"sha256": "c" * 64, "command": f"{CMD} size=words4", "train_summary": {"images_seen": 5},
             "regenerate": f"{CMD} size=words3 ship=false && {CMD} size=words4"}
    (tmp_path / "weights.json").write_text(json.dumps({"otter-emb-x": entry}))
    monkeypatch.setattr(weights, "MANIFEST", tmp_path / "weights.json")
    got = lineage(str(tmp_path / "runs" / "words4" / "w.safetensors"), f"{CMD} size=hues")
    assert got["regenerate"] == (f"{CMD} size=words3 ship=false && {CMD} size=words4 ship=false && "
                                 f"{CMD} size=hues")
    assert got["continued_from"]["sha256"] == "c" * 64 and got["continued_from"]["images_seen"] == 5
    # another run name matches nothing shipped: its own command only
    assert lineage(str(tmp_path / "runs" / "other" / "w.safetensors"), f"{CMD} size=hues") == {
        "regenerate": f"{CMD} size=hues"}


@pytest.mark.parametrize("init", [None, "none", "shipped", "otter-emb-small"])
def test_weights_not_from_a_run_folder_regenerate_with_their_own_command(init, tmp_path):
    assert lineage(init, f"{CMD} size=small") == {"regenerate": f"{CMD} size=small"}


def test_continuing_from_the_shipped_file_keeps_its_chain(tmp_path, monkeypatch):
    """init=shipped names the model's own asset, which shipping the new run replaces: the chain must be
    read from the asset's record first, or it would start from the new weights themselves."""
    from otter_exp.pretrain import weights

    (tmp_path / "otter-emb-x.safetensors").write_bytes(b"old weights")
    entry = {"sha256": weights.file_digest(tmp_path / "otter-emb-x.safetensors", "sha256"),
             "command": f"{CMD} size=long", "train_summary": {"images_seen": 3, "minutes": 1.0},
             "regenerate": f"{CMD} size=a ship=false && {CMD} size=long"}
    (tmp_path / "weights.json").write_text(json.dumps({"otter-emb-x": entry}))
    monkeypatch.setattr(weights, "MANIFEST", tmp_path / "weights.json")
    monkeypatch.setattr(weights, "WEIGHTS_DIR", tmp_path)
    got = lineage("shipped", f"{CMD} size=fresh", model="otter-emb-x")
    assert got["regenerate"] == f"{CMD} size=a ship=false && {CMD} size=long ship=false && {CMD} size=fresh"
    assert got["continued_from"]["images_seen"] == 3
    # a model with nothing shipped has no chain to keep
    assert lineage("shipped", f"{CMD} size=fresh", model="otter-emb-y") == {"regenerate": f"{CMD} size=fresh"}


def test_the_loader_names_the_recorded_chain_when_the_file_is_missing(tmp_path, monkeypatch):
    manifest = tmp_path / "weights.json"
    chain = f"{CMD} size=a ship=false && {CMD} size=b"
    entry = {"file": "weights/x.safetensors", "sha256": "0" * 64, "regenerate": chain}
    manifest.write_text(json.dumps({"otter-emb-small-conv": entry}))
    monkeypatch.setattr(embedded, "ASSETS", tmp_path)
    monkeypatch.setattr(embedded, "MANIFEST", manifest)
    with pytest.raises(FileNotFoundError, match="missing.*size=a ship=false && .*size=b"):
        embedded.shipped_weights("otter-emb-small-conv")
    # A model without a recorded chain falls back to the size named after it.
    assert embedded.regenerate_command("otter-emb-tiny") == f"{CMD} size=tiny"


def test_a_copy_of_shipped_weights_takes_the_shipped_record(tmp_path, monkeypatch):
    """A fresh clone has the asset but not the run folder that made it: a size continuing from a copy
    of the shipped file inherits the manifest's chain (matched by checksum)."""
    from otter_exp.pretrain import weights

    copy = tmp_path / "runs" / "long" / "w.safetensors"
    copy.parent.mkdir(parents=True)
    copy.write_bytes(b"shipped bytes")
    chain = f"{CMD} size=a ship=false && {CMD} size=long"
    entry = {
        "sha256": weights.file_digest(copy, "sha256"),
        "command": f"{CMD} size=long",
        "train_summary": {"images_seen": 7, "minutes": 2.0},
        "continued_from": {"command": f"{CMD} size=a ship=false"},
        "regenerate": chain,
    }
    manifest = tmp_path / "weights.json"
    manifest.write_text(json.dumps({"otter-emb-x": entry, "otter-emb-y": {"sha256": "1" * 64}}))
    monkeypatch.setattr(weights, "MANIFEST", manifest)
    got = lineage(str(copy), f"{CMD} size=words")
    # The shipped run's own step no longer ships: the last command of the chain does.
    assert got["regenerate"] == f"{CMD} size=a ship=false && {CMD} size=long ship=false && {CMD} size=words"
    assert got["continued_from"]["command"] == f"{CMD} size=long ship=false"
    assert got["continued_from"]["images_seen"] == 7
    assert got["continued_from"]["continued_from"]["command"] == f"{CMD} size=a ship=false"
    # Bytes that match no shipped file keep only their own command.
    copy.write_bytes(b"other bytes")
    assert lineage(str(copy), f"{CMD} size=words") == {"regenerate": f"{CMD} size=words"}
