"""The cores a stage may use (runtime/cores.py): explicit counts, the environment's pin, the machine."""

import pytest
import torch

from otter_exp.runtime import cores


@pytest.fixture
def no_pins(monkeypatch):
    for name in cores.ENV_OVERRIDES:
        monkeypatch.delenv(name, raising=False)


def test_explicit_count_wins(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert cores.resolve_workers(3) == 3


def test_auto_follows_the_environment_pin_then_the_machine(monkeypatch, no_pins):
    monkeypatch.setattr(cores.os, "cpu_count", lambda: 2)
    assert cores.resolve_workers(0) == 2
    assert cores.resolve_workers(0, world_size=2) == 1  # two DDP ranks share the two cores
    monkeypatch.setattr(cores.os, "cpu_count", lambda: 96)
    assert cores.resolve_workers(0) == cores.MAX_AUTO_WORKERS
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert cores.resolve_workers(0) == 1  # a user sharing the machine pinned one thread
    monkeypatch.setenv("OTTER_THREADS", "4")
    assert cores.resolve_workers(0) == 4


def test_negative_is_refused():
    with pytest.raises(ValueError, match="workers=-2"):
        cores.resolve_workers(-2)


def test_torch_threads_restores_the_previous_count():
    before = torch.get_num_threads()
    with cores.torch_threads(before + 1) as n:
        assert n == before + 1 == torch.get_num_threads()
    assert torch.get_num_threads() == before
    with pytest.raises(RuntimeError), cores.torch_threads(before + 1):
        raise RuntimeError("a failing stage")
    assert torch.get_num_threads() == before


def test_small_collections_stay_in_one_process():
    assert cores.collection_workers(2, 200) == 2
    assert cores.collection_workers(8, 3 * cores.EPISODES_PER_WORKER) == 3
    assert cores.collection_workers(2, cores.EPISODES_PER_WORKER - 1) == 1  # the tiny config: no pool
