import open_clip
import pytest
import torch

from otter_exp.models.embedded import MODEL_NAMES, VOCAB, WordTokenizer, register_model_configs
from otter_exp.pretrain.vocab import build_vocab


def test_shipped_vocab_matches_catalog():
    tok = WordTokenizer.load(VOCAB)
    assert tok.vocab == build_vocab(), "run `python -m otter_exp.pretrain.vocab` and retrain"
    assert tok.context_length >= 15


def test_eot_is_largest_id_and_argmax_finds_it():
    tok = WordTokenizer.load()
    ids = tok(["pick up the red cube", "a", "put the blue sphere in the gray bowl"])
    assert ids.shape == (3, tok.context_length) and ids.dtype == torch.long
    eot = ids.argmax(-1)
    assert (ids[torch.arange(3), eot] == tok.vocab_size - 1).all()
    assert eot.tolist() == [6, 2, 9]
    assert (ids[:, 0] == tok.sot_id).all()


def test_unknown_and_overlong_text():
    tok = WordTokenizer.load()
    assert tok(["a zebra"])[0, 2].item() == tok.unk_id
    long = tok([" ".join(["cube"] * 40)])[0]
    assert long[-1].item() == tok.eot_id and (long[1:-1] == tok.index["cube"]).all()
    with pytest.raises(ValueError):
        tok(["a"], context_length=77)


def test_model_configs_match_vocab():
    register_model_configs()
    tok = WordTokenizer.load()
    for name in MODEL_NAMES:
        cfg = open_clip.get_model_config(name)
        assert cfg["text_cfg"]["vocab_size"] == tok.vocab_size
        assert cfg["text_cfg"]["context_length"] == tok.context_length
