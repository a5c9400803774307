"""Arrays kept on disk between processes: the truth trajectories (:func:`navtrade.trajectory.truth_at`).

A command's truth costs ~0.03 s to compute, but computing it needs scipy's ``Rotation``,
and importing ``scipy.spatial`` costs ~0.1 s more than the rest of scipy that numba loads
anyway: the whole search of a default ``critical interval`` takes ~0.3 s. A truth read back
from disk needs neither.

Where: ``$NAVTRADE_CACHE_DIR``, else ``$XDG_CACHE_HOME/navtrade``, else
``~/.cache/navtrade``; ``NAVTRADE_CACHE_DIR=""`` turns the disk cache off. It is an
optimization only: where the directory cannot be made or written, or an entry cannot be
read or is damaged (numpy's ``.npz`` is a zip: each array's CRC is checked on reading), the
result is computed as without it.

What keeps it right: an entry's key is a SHA-256 of its inputs (the caller's JSON) and of
every source file of the package and the numpy and scipy versions, so a change of code
or library is a new key and never reads an old entry. Entries are written to a temporary
file and renamed into place (concurrent processes never see half a file) and hold no
pickles (``allow_pickle=False``). At most :data:`MAX_ENTRIES` entries of a kind are kept,
the least recently used (by modification time, touched on each read) removed first.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

CACHE_DIR_ENV = "NAVTRADE_CACHE_DIR"
MAX_ENTRIES = 32
"""Entries kept per kind (a paper-flight truth is ~2 MB on disk)."""


def cache_dir() -> Path | None:
    """The disk cache's directory, None when ``NAVTRADE_CACHE_DIR`` is set empty."""
    configured = os.environ.get(CACHE_DIR_ENV)
    if configured is not None:
        return Path(configured) if configured else None
    base = os.environ.get("XDG_CACHE_HOME")
    if not base:
        try:
            base = Path.home() / ".cache"
        except RuntimeError:  # no home directory: no cache
            return None
    return Path(base) / "navtrade"


@functools.cache
def _code_digest() -> str:
    """SHA-256 of the package's source files and the numpy and scipy versions."""
    import scipy

    package = Path(__file__).resolve().parent
    digest = hashlib.sha256(f"numpy {np.__version__} scipy {scipy.__version__}".encode())
    for path in sorted(package.rglob("*.py")):
        digest.update(str(path.relative_to(package)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def arrays(kind: str, inputs: object, compute: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """``compute()`` (a dict of arrays), read from the disk cache when an entry for ``kind``
    and ``inputs`` (JSON-serializable, all that the result depends on) exists, else computed
    and stored there."""
    directory = cache_dir()
    if directory is None:
        return compute()
    key = hashlib.sha256(json.dumps([kind, inputs, _code_digest()], sort_keys=True).encode()).hexdigest()
    path = directory / kind / f"{key}.npz"
    found = _read(path)
    if found is not None:
        return found
    result = compute()
    _write(path, result)
    return result


def _read(path: Path) -> dict[str, np.ndarray] | None:
    if not path.is_file():  # also what is not a regular file (a FIFO would block the read)
        return None
    try:
        with np.load(path, allow_pickle=False) as entry:
            found = {name: entry[name] for name in entry.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        return None
    with contextlib.suppress(OSError):  # a read-only cache still serves its entries
        os.utime(path)
    return found


def _write(path: Path, result: dict[str, np.ndarray]) -> None:
    temporary = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp", delete=False) as handle:
            temporary = Path(handle.name)
            np.savez(handle, **result)
        os.replace(temporary, path)
        temporary = None
        _evict(path.parent)
    except OSError:
        pass
    finally:
        if temporary is not None:
            temporary.unlink(missing_ok=True)


def _evict(directory: Path) -> None:
    """Remove the least recently used entries beyond :data:`MAX_ENTRIES` (ones another
    process removed meanwhile are skipped)."""
    entries = []
    for entry in directory.glob("*.npz"):
        with contextlib.suppress(OSError):
            entries.append((entry.stat().st_mtime, entry))
    for _, entry in sorted(entries)[: max(0, len(entries) - MAX_ENTRIES)]:
        entry.unlink(missing_ok=True)
