"""The result store: atomic chunks, union on read, temporary files skipped, corrupt chunks named."""

from __future__ import annotations

import numpy as np
import pytest

from verigan._errors import StoreError
from verigan.pipeline.store import Store, key_of, write_bytes_atomic


def test_chunks_round_trip_and_union(tmp_path):
    store = Store(tmp_path / "store")
    assert store.chunks("k") == {}
    store.open("k", {"what": "test"})
    store.put("k", 0, {"a": np.arange(3.0)})
    store.put("k", 2, {"a": np.arange(2.0) + 10})
    got = store.chunks("k")
    assert sorted(got) == [0, 2]
    np.testing.assert_array_equal(got[2]["a"], [10.0, 11.0])
    assert (store.folder("k") / "key.json").read_text().strip().startswith("{")


def test_tmp_files_are_ignored(tmp_path):
    store = Store(tmp_path)
    store.put("k", 0, {"a": np.zeros(1)})
    (store.folder("k") / ".chunk-00001.npz.123.tmp").write_bytes(b"half a zip")
    assert sorted(store.chunks("k")) == [0]


def test_corrupt_chunk_is_named(tmp_path):
    store = Store(tmp_path)
    store.put("k", 0, {"a": np.zeros(1)})
    bad = store.folder("k") / "chunk-00001.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(StoreError, match="chunk-00001.npz: unreadable store chunk"):
        store.chunks("k")


def test_a_chunk_that_is_npy_or_has_a_corrupt_member_is_named(tmp_path):
    """Not only unreadable zips: a plain .npy under a chunk's name, and a zip whose member fails its CRC."""
    import zipfile

    store = Store(tmp_path)
    bad = store.put("k", 1, {"a": np.arange(1000.0)})
    with open(bad, "wb") as f:
        np.save(f, np.zeros(3))
    with pytest.raises(StoreError, match="chunk-00001.npz: unreadable store chunk .*single .npy"):
        store.chunks("k")
    with zipfile.ZipFile(bad, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("a.npy", b"\x93NUMPY" + b"x" * 4000)
    data = bytearray(bad.read_bytes())
    data[60:80] = b"\0" * 20  # inside the compressed member
    bad.write_bytes(bytes(data))
    with pytest.raises(StoreError, match="chunk-00001.npz: unreadable store chunk"):
        store.chunks("k")


def test_key_depends_on_every_part():
    a = np.arange(4.0)
    base = key_of({"tol": 0.1}, a)
    assert base == key_of({"tol": 0.1}, a.copy())
    assert base != key_of({"tol": 0.2}, a)
    assert base != key_of({"tol": 0.1}, a + 1e-12)
    assert base != key_of({"tol": 0.1}, a.astype(np.float32))


def test_atomic_write_replaces(tmp_path):
    path = tmp_path / "x.txt"
    write_bytes_atomic(path, b"one")
    write_bytes_atomic(path, b"two")
    assert path.read_bytes() == b"two"
    assert [p.name for p in tmp_path.iterdir()] == ["x.txt"]


def test_a_write_deletes_the_temporaries_of_killed_writers_only(tmp_path):
    """A kill mid-write leaves ``.<name>.<pid>.tmp``; the next write of that file removes it when the pid is
    gone, and leaves a live process's (here: this one's parent) and other files' alone."""
    import os
    import subprocess
    import sys

    from verigan.pipeline.store import write_npz_atomic

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = tmp_path / f".b.npz.{int(gone.stdout)}.tmp"
    live = tmp_path / f".b.npz.{os.getppid()}.tmp"
    other = tmp_path / f".c.npz.{int(gone.stdout)}.tmp"
    for f in (dead, live, other):
        f.write_bytes(b"half")
    write_npz_atomic(tmp_path / "b.npz", {"a": np.zeros(2)})
    assert not dead.exists() and live.exists() and other.exists()
    assert np.load(tmp_path / "b.npz")["a"].shape == (2,)
