"""The one store (data/store.py): tensordict's layout, copy-on-write reading, size checks before mapping."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from otter_exp.data import store


def _spec():
    meta = lambda *shape, dtype=torch.float32: torch.empty(shape, dtype=dtype, device="meta")
    return TensorDict({("pixels", "wrist"): meta(6, 2, 2, 3, dtype=torch.uint8), "proprio": meta(6, 10),
                       "flags": meta(6, dtype=torch.bool)}, batch_size=[6], device="meta")


def test_leaf_files_are_where_tensordict_puts_them(tmp_path):
    """The naming the reader relies on (to check sizes before mapping) is tensordict's own."""
    store.allocate_store(tmp_path / "td", _spec())
    loaded = TensorDict.load_memmap(tmp_path / "td")
    theirs = {store.key_name(k): v.filename for k, v in loaded.items(True, True)}
    assert {k: str(p) for k, p in store.leaf_files(tmp_path / "td").items()} == theirs
    assert sorted(theirs) == ["flags", "pixels/wrist", "proprio"]


def test_open_store_is_copy_on_write_and_locked(tmp_path):
    td = store.allocate_store(tmp_path / "td", _spec())
    td["proprio"][:] = torch.arange(60.0).view(6, 10)
    store.sync(tmp_path / "td")
    ro = store.open_store(tmp_path / "td")
    assert type(ro["proprio"]) is torch.Tensor and ro.batch_size == (6,)
    torch.testing.assert_close(ro["proprio"], torch.arange(60.0).view(6, 10))
    ro["proprio"][0] = -1.0  # stays in this process
    torch.testing.assert_close(store.open_store(tmp_path / "td")["proprio"][0], torch.arange(10.0))
    with pytest.raises(RuntimeError):
        ro["new"] = torch.zeros(6)


def test_a_short_file_is_refused_and_not_extended(tmp_path):
    store.allocate_store(tmp_path / "td", _spec())
    f = store.leaf_file(tmp_path / "td", ("pixels", "wrist"))
    f.write_bytes(f.read_bytes()[:-4])
    for opener in (store.open_store, store.open_writable):
        with pytest.raises(store.StoreError, match=r"pixels/wrist\.memmap has 68 bytes.* needs 72"):
            opener(tmp_path / "td")
    assert f.stat().st_size == 68


def test_a_directory_without_layout_is_not_a_store(tmp_path):
    (tmp_path / "td").mkdir()
    with pytest.raises(store.StoreError, match="no meta.json"):
        store.open_store(tmp_path / "td")
