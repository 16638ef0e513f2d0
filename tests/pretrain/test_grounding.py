"""Per-token grounding metrics on a few held-out point renders."""

import pytest
import torch

from otter_exp.models.embedded import WordTokenizer, create_embedded
from otter_exp.pretrain.corpus import generate
from otter_exp.pretrain.data import Corpus
from otter_exp.pretrain.grounding import OBJECT_ROLES, probes, token_grounding


@pytest.fixture(scope="module")
def point_corpus(tmp_path_factory):
    path = tmp_path_factory.mktemp("point") / "point"
    generate(path, 12, "point", seed=3, size=96, progress=False)
    return Corpus(path)


def test_probes_use_the_worlds_instruction_templates(point_corpus):
    rec = point_corpus.records[0]
    texts = [t for t, _ in probes(rec)]
    o = rec["objects"][0]
    assert texts[0] == f"the {o['color']} {o['shape']}"  # the sentence-embedding probe comes first
    assert all(f"{o['color']} {o['shape']}" in t for t in texts)


def test_token_grounding_reports_every_role_per_group(point_corpus):
    torch.manual_seed(0)
    clip = create_embedded("otter-emb-tiny", "none")
    out = token_grounding(clip, WordTokenizer.load(), point_corpus, readouts=("attn",))
    point = out["pointing"]["attn"]
    for role in ("sentence", *OBJECT_ROLES, "best_object"):
        assert role in point and all(0 <= v["acc"] <= 1 for v in point[role].values())
    assert out["best_roles"]["attn"]["best_object"] in OBJECT_ROLES
    assert set(out["centre_px"]["attn"]["eot"]) == {"14.3", "100.0"}
    assert out["centre_px"]["attn"]["eot"]["14.3"]["median"] >= 0
