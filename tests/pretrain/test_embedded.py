"""The shipped weights: they load offline through open_clip, reproduce their recorded zero-shot
accuracy, and a missing or corrupt file is refused with the command that regenerates it."""

import json
import shutil
from pathlib import Path

import open_clip
import pytest
import torch

from otter_exp.models import embedded
from otter_exp.pretrain.evaluate import probe_small_accuracy

# Tolerance on the fixed 60-image probe set: 3 images (0.05) for renderer differences across machines.
TOLERANCE = 0.05
DEFAULT = {
    "name": "emb_small",
    "kind": "embedded",
    "model": "otter-emb-small",
    "pretrained": "shipped",
    "image_size": 96,
}


def test_default_encoder_yaml_matches_a_shipped_model():
    from otter_exp.config import compose

    y = compose([]).encoder  # the root default (conf/config.yaml, conf/scale/cpu.yaml)
    assert y.kind == "embedded" and y.pretrained == "shipped" and y.model in embedded.read_manifest()
    embedded.register_model_configs()
    cfg = open_clip.get_model_config(y.model)
    assert y.image_size == cfg["vision_cfg"]["image_size"]
    assert y.feature_dim == cfg["embed_dim"] and y.readout in ("attn", "value", "out")


SHIPPED = sorted(embedded.read_manifest())  # every model with weights in otter_exp/assets


@pytest.fixture(scope="module")
def probe_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("probe")  # rendered once, shared by the models


@pytest.mark.parametrize("model", SHIPPED)
def test_shipped_weights_reproduce_recorded_zero_shot(model, probe_dir):
    embedded.register_model_configs()
    size = open_clip.get_model_config(model)["vision_cfg"]["image_size"]
    clip, tok = embedded.load_embedded({**DEFAULT, "name": model, "model": model, "image_size": size})
    assert isinstance(clip, open_clip.CLIP) and not clip.training
    metrics = json.loads((embedded.ASSETS / "metrics" / f"{model}.json").read_text())
    got = probe_small_accuracy(clip, tok, probe_dir)
    for task in ("color", "shape"):
        assert abs(got[task] - metrics["probe_small"][task]) <= TOLERANCE, (task, got, metrics["probe_small"])


def test_dense_zero_shot_reads_shape_from_the_object_patches(probe_dir):
    """``shape_dense`` reads the object's own X_attn patches (what Eq. 4 selects from): the shipped
    default names shapes there far above chance, an untrained tower of the same architecture does not."""
    model = "otter-emb-small-conv"
    trained = embedded.create_embedded(model, "shipped")
    torch.manual_seed(0)
    untrained = embedded.create_embedded(model, "none")
    tok = embedded.WordTokenizer.load()
    got = probe_small_accuracy(trained, tok, probe_dir)
    blind = probe_small_accuracy(untrained, tok, probe_dir)
    assert got["shape_dense"] > 0.5 and blind["shape_dense"] < 0.4, (got, blind)


@pytest.mark.parametrize("model", SHIPPED)
def test_shipped_weights_are_small_fp16_and_match_their_encoder_yaml(model):
    from omegaconf import OmegaConf
    from safetensors import safe_open

    entry = embedded.read_manifest()[model]
    path = embedded.ASSETS / entry["file"]
    assert entry["dtype"] == "float16" and path.stat().st_size == entry["bytes"] < 16 * 2**20
    with safe_open(str(path), framework="pt") as f:
        floats = [f.get_tensor(k).dtype for k in f.keys() if f.get_tensor(k).is_floating_point()]
    assert floats and all(d == torch.float16 for d in floats)
    size = model.removeprefix("otter-emb-")
    name = f"emb_{size.replace('-', '_')}.yaml"  # otter-emb-small-128 -> emb_small_128.yaml
    y = OmegaConf.load(Path(__file__).resolve().parents[2] / "conf" / "encoder" / name)
    embedded.register_model_configs()
    assert y.model == model and y.feature_dim == open_clip.get_model_config(model)["embed_dim"]


@pytest.fixture()
def fake_assets(tmp_path, monkeypatch):
    """A copy of the assets folder the loader is pointed at, so a test can damage it."""
    root = tmp_path / "assets"
    entry = embedded.read_manifest()["otter-emb-small"]
    (root / "weights").mkdir(parents=True)
    shutil.copy(embedded.ASSETS / entry["file"], root / entry["file"])
    shutil.copy(embedded.MANIFEST, root / "weights.json")
    monkeypatch.setattr(embedded, "ASSETS", root)
    monkeypatch.setattr(embedded, "MANIFEST", root / "weights.json")
    return root / entry["file"]


def test_corrupt_file_is_refused_with_the_regeneration_command(fake_assets):
    data = bytearray(fake_assets.read_bytes())
    data[len(data) // 2] ^= 0xFF
    fake_assets.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="corrupt.*python -m otter_exp.pretrain_encoder size=small"):
        embedded.load_embedded(DEFAULT)


def test_missing_file_is_refused_with_the_regeneration_command(fake_assets):
    fake_assets.unlink()
    with pytest.raises(FileNotFoundError, match="missing.*python -m otter_exp.pretrain_encoder size=small"):
        embedded.load_embedded(DEFAULT)


def test_bad_config_fails_clearly():
    with pytest.raises(ValueError, match="unknown embedded model"):
        embedded.load_embedded({**DEFAULT, "model": "ViT-B-32"})
    with pytest.raises(ValueError, match="image_size"):
        embedded.load_embedded({**DEFAULT, "pretrained": "none", "image_size": 224})


def test_untrained_option_is_random_init():
    torch.manual_seed(0)
    a, _ = embedded.load_embedded({**DEFAULT, "pretrained": "none"})
    b, _ = embedded.load_embedded(DEFAULT)
    assert not torch.allclose(a.visual.proj, b.visual.proj)


def test_a_larger_image_model_starts_from_the_smaller_ones_weights():
    big = embedded.create_resized("otter-emb-small-128", "otter-emb-small")
    small = embedded.create_embedded("otter-emb-small", "shipped")
    assert big.visual.grid_size == (16, 16) and big.visual.positional_embedding.shape == (257, 96)
    # Everything but the grid of position embeddings is carried over unchanged.
    s, b = small.state_dict(), big.state_dict()
    assert all(torch.equal(s[k].float(), b[k]) for k in s if k != "visual.positional_embedding")
    assert torch.equal(s["visual.positional_embedding"][0].float(), b["visual.positional_embedding"][0])
    # The interpolated grid keeps the corner embeddings close to the source's corners.
    pe_s = s["visual.positional_embedding"][1:].float().reshape(12, 12, -1)
    pe_b = b["visual.positional_embedding"][1:].reshape(16, 16, -1)
    cos = torch.nn.functional.cosine_similarity(pe_s[0, 0], pe_b[0, 0], dim=0)
    assert cos > 0.8
    x = torch.randn(1, 3, 128, 128)
    assert big.encode_image(x).shape == (1, 96)


def test_a_model_of_other_widths_cannot_initialise_another():
    with pytest.raises(ValueError, match="cannot initialise"):
        embedded.create_resized("otter-emb-small-128", "otter-emb-base")
    with pytest.raises(ValueError, match="unknown embedded model"):
        embedded.create_resized("otter-emb-small-128", "otter-emb-huge")


def test_a_conv_stem_model_starts_from_the_linear_patch_ones_weights_and_round_trips(tmp_path):
    from otter_exp.pretrain.weights import save_fp16

    conv = embedded.create_resized("otter-emb-small-conv", "otter-emb-small")
    small = embedded.create_embedded("otter-emb-small", "shipped")
    assert isinstance(conv.visual.conv1, embedded.ConvStem)
    # Everything but the patch embedding is carried over unchanged; the stem starts fresh.
    s, c = small.state_dict(), conv.state_dict()
    assert all(torch.equal(s[k].float(), c[k]) for k in s if not k.startswith("visual.conv1."))
    assert not any(k.startswith("visual.conv1.") and k in s for k in c if k != "visual.conv1.weight")
    x = torch.rand(2, 3, 96, 96)
    tokens = conv.visual.conv1(x)  # (B, width, grid, grid), as the linear embedding gives
    assert tokens.shape == small.visual.conv1(x).shape == (2, 96, 12, 12)
    # Saved as fp16 and loaded back through the shipped-weights path: the same tower.
    path = save_fp16(conv, tmp_path / "conv.safetensors")
    back = embedded.create_embedded("otter-emb-small-conv", str(path)).float()
    with torch.no_grad():
        a, b = conv.eval().encode_image(x), back.encode_image(x)
    assert torch.allclose(a, b, atol=2e-2) and not torch.allclose(a, small.float().encode_image(x), atol=2e-2)


def test_a_conv_stem_must_reach_the_patch_size():
    with pytest.raises(ValueError, match="patch 4, not the model's 8"):
        embedded.ConvStem(96, 8, [16, 32])


def test_held_out_sets_are_rendered_per_image_size(tmp_path):
    import json as _json

    from otter_exp.pretrain.evaluate import ensure_eval_sets

    p96, q96 = ensure_eval_sets(tmp_path, 96, n_point=2, n_probe=2)
    p64, q64 = ensure_eval_sets(tmp_path, 64, n_point=2, n_probe=2)
    assert p96 == tmp_path / "point" and p64 == tmp_path / "64px" / "point"
    for path, size in ((p96, 96), (q96, 96), (p64, 64), (q64, 64)):
        assert _json.loads((path / "meta.json").read_text())["image_size"] == size
    # A set of another size at the expected place is rendered again, not reused.
    shutil.rmtree(tmp_path / "64px")
    shutil.copytree(tmp_path / "point", tmp_path / "64px" / "point")
    p64, _ = ensure_eval_sets(tmp_path, 64, n_point=2, n_probe=2)
    assert _json.loads((p64 / "meta.json").read_text())["image_size"] == 64
