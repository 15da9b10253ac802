"""A content-addressed, resumable result store: ``ROOT/<key>/chunk-NNNNN.npz`` plus ``ROOT/<key>/key.json``.

A key is the sha256 of everything a result depends on (network weights, cells, settings; `key_of`), so a rerun
with the same inputs finds its finished work and different inputs never mix. Each chunk file holds one group
of finished results (e.g. 64 cells' control bounds) and is written atomically: a temporary file in the same
folder, fsync, `os.replace`, then fsync of the folder. A process killed at any moment (SIGKILL) therefore
leaves only whole chunks and, at worst, a stray ``.*.tmp`` file, which readers ignore and the next write of
the same file deletes. This module is the one reader and writer of that layout.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import re
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from verigan._errors import StoreError

_CHUNK = re.compile(r"^chunk-(\d{5,})\.npz$")

STORE_VERSION = 7
"""The version of what the stages store, part of every stage's key: a change of layout or meaning bumps it."""

Progress = Callable[[str, int, int], None]
"""``progress(stage, done, total)``: stage is "bounds", "refine", "recall" or "simulate"."""


def no_progress(stage: str, done: int, total: int) -> None:
    """A `Progress` that shows nothing."""
    del stage, done, total


def key_of(*parts) -> str:
    """sha256 hex of JSON-able parts and numpy arrays (dtype, shape and bytes), in order."""
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, np.ndarray):
            a = np.ascontiguousarray(part)
            h.update(f"array {a.dtype.str} {a.shape}".encode())
            h.update(a.tobytes())
        else:
            h.update(json.dumps(part, sort_keys=True, default=str).encode())
        h.update(b"\0")
    return h.hexdigest()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _atomic_write(path: Path, write) -> None:
    _remove_stale_temporaries(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _remove_stale_temporaries(path: Path) -> None:
    """Delete the temporary files of earlier writes of ``path`` whose process is gone (killed mid-write)."""
    for tmp in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        pid = tmp.name[len(path.name) + 2 : -len(".tmp")]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            tmp.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def write_npz_atomic(path, arrays: dict[str, Any]) -> None:
    """Write an ``.npz`` so that readers see the old file or the whole new one, never a part."""
    _atomic_write(Path(path), lambda f: np.savez(f, **arrays))


def write_bytes_atomic(path, data: bytes) -> None:
    """Write a file atomically (tmp + fsync + `os.replace`)."""
    _atomic_write(Path(path), lambda f: f.write(data))


class Store:
    """Chunks of results under ``root``, grouped by key (a folder per key).

    Arguments:
        root: the store folder (created on first write).
    """

    def __init__(self, root):
        self.root = Path(root)

    def folder(self, key: str) -> Path:
        return self.root / key

    def open(self, key: str, description: dict) -> Path:
        """Create the key's folder with ``key.json`` (what the key stands for) if new; returns the folder."""
        folder = self.folder(key)
        folder.mkdir(parents=True, exist_ok=True)
        meta = folder / "key.json"
        if not meta.exists():
            text = json.dumps(description, sort_keys=True, indent=1, default=str).encode()
            _atomic_write(meta, lambda f: f.write(text))
        return folder

    def put(self, key: str, index: int, arrays: dict[str, Any]) -> Path:
        """Write chunk ``index`` of ``key`` atomically (replacing an equal one from an earlier run)."""
        folder = self.folder(key)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"chunk-{index:05d}.npz"
        _atomic_write(path, lambda f: np.savez(f, **arrays))
        return path

    def chunks(self, key: str) -> dict[int, dict[str, np.ndarray]]:
        """Every finished chunk of ``key``: index -> arrays (empty when nothing is stored yet).

        Raises:
            StoreError: a chunk file that cannot be read (the message names it); temporary files are skipped.
        """
        folder = self.folder(key)
        if not folder.is_dir():
            return {}
        out = {}
        for path in sorted(folder.iterdir()):
            m = _CHUNK.match(path.name)
            if m is None:
                continue
            try:
                with open(path, "rb") as f:
                    data = np.load(f, allow_pickle=False)
                    if not isinstance(data, np.lib.npyio.NpzFile):
                        raise ValueError("a single .npy array, not an .npz archive")
                    with data:
                        arrays = {k: data[k] for k in data.files}
                if not all(isinstance(a, np.ndarray) for a in arrays.values()):
                    raise ValueError("a member that is not .npy data")
                out[int(m.group(1))] = arrays
            except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error) as e:
                raise StoreError(
                    f"{path}: unreadable store chunk ({e})",
                    hint="delete the file; the run recomputes that chunk",
                ) from None
        return out
