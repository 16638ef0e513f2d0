"""The entry point's torch thread count: env overrides first, one thread on small machines."""

import pytest
import torch

from otter_exp import __main__ as entry


@pytest.fixture
def restore_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_env_overrides_and_small_machine_default(monkeypatch, restore_threads):
    monkeypatch.setenv("OTTER_THREADS", "2")
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert entry.set_torch_threads() == 2
    monkeypatch.delenv("OTTER_THREADS")
    monkeypatch.delenv("OMP_NUM_THREADS")
    monkeypatch.setattr(entry.os, "cpu_count", lambda: 2)
    assert entry.set_torch_threads() == 1
    torch.set_num_threads(3)
    monkeypatch.setattr(entry.os, "cpu_count", lambda: 64)
    assert entry.set_torch_threads() == 3  # a big machine keeps torch's own choice
