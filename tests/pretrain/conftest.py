"""Small rendered corpora shared by the pretraining tests (rendered once per session)."""

import pytest
import torch

from otter_exp.pretrain.corpus import generate


@pytest.fixture(scope="session", autouse=True)
def _threads():
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def train_corpus(tmp_path_factory):
    path = tmp_path_factory.mktemp("corpus") / "train"
    generate(path, 24, "train", seed=5, size=96, progress=False)
    return path
