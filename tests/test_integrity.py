"""The hashing helpers: when the full check runs, what the cheap stamp sees, torn-line repair."""

from __future__ import annotations

import hashlib
import os

import pytest

from otter_exp.runtime.appfiles import AppFileError, drop_torn_tail, read_json
from otter_exp.runtime.integrity import IntegrityError, check_digests, file_digest, stamp, verify_on_reuse


def test_file_digest_is_the_plain_hash_of_the_bytes(tmp_path, monkeypatch):
    import otter_exp.runtime.integrity as I

    monkeypatch.setattr(I, "CHUNK_BYTES", 7)  # many chunks
    f = tmp_path / "x.bin"
    f.write_bytes(os.urandom(100))
    assert file_digest(f) == hashlib.sha256(f.read_bytes()).hexdigest()
    assert file_digest(f, "blake2b") == hashlib.blake2b(f.read_bytes(), digest_size=16).hexdigest()
    assert file_digest(f, n=16) == file_digest(f)[:16]


def test_full_check_runs_on_adoption_and_after_a_change_only(tmp_path):
    f = tmp_path / "data.bin"
    f.write_bytes(os.urandom(300_000))
    files, calls = {"data": f}, []
    recorded = verify_on_reuse(files, None, lambda: calls.append(1))  # adoption: nothing recorded yet
    assert calls == [1]
    assert verify_on_reuse(files, recorded, lambda: calls.append(1)) == recorded and calls == [1]
    # A change that keeps the size and puts the mtime back is still seen by the sampled blocks.
    st = f.stat()
    with open(f, "r+b") as h:
        h.write(b"\0" * 8)
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert stamp(f)["mtime_ns"] == recorded["data"]["mtime_ns"]
    verify_on_reuse(files, recorded, lambda: calls.append(1))
    assert calls == [1, 1]
    # A product this process just wrote is not read again.
    verify_on_reuse(files, None, lambda: calls.append(1), fresh=True)
    assert calls == [1, 1]


def test_check_digests_names_the_damaged_file_and_the_fix(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.write_bytes(b"good")
    b.write_bytes(b"bad!")
    digests = {"a": file_digest(a), "b": file_digest(a)}
    with pytest.raises(IntegrityError, match=rf"thing is damaged: {b} has sha256.*; rebuild it"):
        check_digests({"a": a, "b": b}, digests, algo="sha256", what="thing", fix="rebuild it")


@pytest.mark.parametrize("text,kept", [("h\n1\n2", "h\n1\n"), ("h\n1\n", "h\n1\n"), ("hea", ""), ("", "")])
def test_drop_torn_tail_keeps_complete_lines(tmp_path, text, kept):
    f = tmp_path / "p.csv"
    f.write_text(text)
    assert drop_torn_tail(f) == len(text) - len(kept) and f.read_text() == kept


def test_read_json_names_the_file_and_the_fix(tmp_path):
    f = tmp_path / "status.json"
    assert read_json(f, "fix", default={}) == {}
    f.write_text('{"state": "run')
    with pytest.raises(AppFileError, match=rf"{f} is damaged \(not valid JSON.*; rerun it"):
        read_json(f, "rerun it")


def test_a_damaged_run_config_names_the_file(tmp_path):
    """config.yaml is read by eval, the probes and the analysis: a torn one says which file and what to do."""
    from analysis.localise import LocaliseError, open_run
    from otter_exp.config import load_run_config
    from otter_exp.evaluation.load import load_policy

    (tmp_path / "config.yaml").write_text("policy: {name: base\n  horizon: [1, 2\n")  # torn mid-write
    for read in (load_run_config, load_policy):
        with pytest.raises(ValueError, match=r"config\.yaml is damaged .*rerun the run's command"):
            read(tmp_path)
    with pytest.raises(LocaliseError, match="config.yaml is damaged"):
        open_run(tmp_path)
    with pytest.raises(FileNotFoundError, match="no config.yaml"):
        load_run_config(tmp_path / "absent")
