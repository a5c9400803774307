"""A resumable, atomic result store for sweeps (``--out STORE.zarr``).

Layout while a sweep runs::

    STORE.zarr.parts/manifest.json      scenario, sweep definition, version, seed, chunk plan
    STORE.zarr.parts/chunk-000017.npz   per-run statistics of one finished chunk

A chunk file is written to a temporary name, fsynced and renamed (then the folder is
fsynced): a file under its final name is always complete, and it is the only record
that the chunk is done. When every chunk is there, the Dataset is assembled batch by
batch (memory bounded by one batch of per-run statistics plus the metric arrays),
written with ``xarray.Dataset.to_zarr`` to ``STORE.zarr.tmp-PID``, renamed to
``STORE.zarr`` and the parts folder is removed. A store or parts folder made from
a different scenario, sweep, seed or navtrade version is refused, never mixed.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import xarray as xr

from navtrade import __version__
from navtrade.analysis.metrics import RunStats
from navtrade.config import ScenarioError
from navtrade.experiments.executors import FIELDS, Chunk, plan_digest
from navtrade.experiments.sweep import Grid, to_dataset

FORMAT = 1
_CHECKED = {
    "scenario_json": "scenario",
    "sweep_json": "sweep definition",
    "seed": "seed",
    "navtrade_version": "navtrade version",
}


def fingerprint(grid: Grid) -> dict:
    """What a store must match to be resumed (the same keys as the Dataset attributes)."""
    return {
        "scenario_json": grid.base.model_dump_json(),
        "sweep_json": json.dumps(grid.definition()),
        "seed": grid.base.montecarlo.seed,
        "navtrade_version": __version__,
    }


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _atomic_write(path: Path, write: Callable) -> None:
    """``write(fh)`` into a temporary file beside ``path``, fsync, rename, fsync the folder."""
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def _fsync_tree(root: Path) -> None:
    for folder, _, files in os.walk(root):
        for name in files:
            fd = os.open(os.path.join(folder, name), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        _fsync_dir(Path(folder))


def assemble(grid: Grid, chunks: Sequence[Chunk], load: Callable[[Chunk], dict]) -> xr.Dataset:
    """The sweep Dataset from chunk results, one batch of cells in memory at a time."""
    batches: dict[tuple[int, ...], list[Chunk]] = {}
    for chunk in chunks:
        batches.setdefault(chunk.cells, []).append(chunk)
    order = tuple(grid.cells[i] for cells in batches for i in cells)

    def stats() -> Iterator[RunStats]:
        for cells, parts in batches.items():
            parts = sorted(parts, key=lambda c: c.start)
            loaded = [load(c) for c in parts]
            arrays = {f: np.concatenate([p[f] for p in loaded], axis=1) for f in FIELDS}
            runs = grid.cells[cells[0]].scenario.montecarlo.runs
            if arrays[FIELDS[0]].shape != (len(cells), runs):
                raise RuntimeError(f"chunks of cells {cells[:3]}...: runs do not cover 0..{runs - 1}")
            for j in range(len(cells)):
                yield RunStats(*(arrays[f][j] for f in FIELDS))

    # to_dataset places each cell by its index, so any cell order works
    return to_dataset(replace(grid, cells=order), stats())


class ResultStore:
    """Finished chunks of one sweep, persisted so that a rerun computes only the rest.

    Parameters
    ----------
    path : the final Zarr store ``*.zarr``; ``None`` for a scratch store (``parts`` given)
        whose Dataset is only returned.
    grid : the sweep.
    parts : the folder of chunk files (default ``PATH.parts``).
    """

    def __init__(self, path: str | os.PathLike | None, grid: Grid, parts: str | os.PathLike | None = None):
        self.path = Path(path) if path is not None else None
        self.parts = Path(parts) if parts is not None else Path(f"{self.path}.parts")
        self.grid = grid
        self.expected = fingerprint(grid)
        self.complete = False
        self.target_s: float | None = None
        self._manifest: dict | None = None
        if self.path is not None and self.path.exists():
            self._check(self._store_attrs(), f"--out {self.path}")
            self.complete = True
        elif (self.parts / "manifest.json").exists():
            self._manifest = self._read_manifest()
            self._check(self._manifest, f"--out {self.path} (unfinished, {self.parts})")
            self.target_s = float(self._manifest["target_s"])

    def _store_attrs(self) -> dict:
        try:
            import zarr

            return dict(zarr.open_group(str(self.path), mode="r").attrs)
        except Exception as err:  # anything unreadable is not ours to overwrite
            raise ScenarioError(
                f"--out {self.path}: exists and is not a readable navtrade sweep store ({type(err).__name__}); "
                "remove it or choose another --out"
            ) from None

    def _read_manifest(self) -> dict:
        try:
            manifest = json.loads((self.parts / "manifest.json").read_text())
            if manifest.get("format") != FORMAT:
                raise ValueError(f"format {manifest.get('format')!r}")
            return manifest
        except (OSError, ValueError, AttributeError) as err:
            raise ScenarioError(
                f"--out {self.path}: {self.parts} is not a navtrade parts folder ({err}); remove it"
            ) from None

    def _check(self, found: dict, where: str) -> None:
        differ = [label for key, label in _CHECKED.items() if found.get(key) != self.expected[key]]
        if differ:
            raise ScenarioError(
                f"{where}: holds a sweep with a different {', '.join(differ)}; "
                "refusing to mix results: remove it or choose another --out"
            )

    def begin(self, chunks: Sequence[Chunk], target_s: float) -> set[int]:
        """Record the plan (or check it against the recorded one); ids of finished chunks."""
        digest = plan_digest(chunks)
        if self._manifest is None:
            self.parts.mkdir(parents=True, exist_ok=True)
            manifest = {"format": FORMAT, **self.expected, "target_s": target_s, "chunks": len(chunks), "plan_sha256": digest}
            _atomic_write(self.parts / "manifest.json", lambda fh: fh.write(json.dumps(manifest, indent=1).encode()))
            self._manifest = manifest
        elif self._manifest.get("plan_sha256") != digest:
            raise ScenarioError(
                f"--out {self.path}: its chunk plan differs from this sweep's; remove {self.parts} to start again"
            )
        for stale in self.parts.glob(".tmp-*"):
            stale.unlink(missing_ok=True)
        if self.path is not None:  # a finish killed before its rename
            for stale in self.path.parent.glob(f"{self.path.name}.tmp-*"):
                shutil.rmtree(stale, ignore_errors=True)
        finished = set()
        by_id = {c.id: c for c in chunks}
        for part in self.parts.glob("chunk-*.npz"):
            try:
                chunk = by_id[int(part.stem.removeprefix("chunk-"))]
                self.load(chunk)
            except Exception:  # unreadable or foreign: compute it again
                part.unlink(missing_ok=True)
                continue
            finished.add(chunk.id)
        return finished

    def _part(self, chunk: Chunk) -> Path:
        return self.parts / f"chunk-{chunk.id:06d}.npz"

    def save(self, chunk: Chunk, stats: dict[str, np.ndarray]) -> None:
        """Persist one finished chunk atomically."""
        arrays = {f: np.asarray(stats[f], dtype=np.float64) for f in FIELDS}
        meta = {"cells": np.asarray(chunk.cells, dtype=np.int64), "start": chunk.start, "stop": chunk.stop}
        _atomic_write(self._part(chunk), lambda fh: np.savez(fh, **meta, **arrays))

    def load(self, chunk: Chunk) -> dict[str, np.ndarray]:
        with np.load(self._part(chunk)) as data:
            if (tuple(data["cells"]), int(data["start"]), int(data["stop"])) != (chunk.cells, chunk.start, chunk.stop):
                raise ValueError(f"{self._part(chunk)} holds another chunk")
            out = {f: data[f] for f in FIELDS}
        if out[FIELDS[0]].shape != (len(chunk.cells), chunk.stop - chunk.start):
            raise ValueError(f"{self._part(chunk)}: wrong shape")
        return out

    def finish(self, chunks: Sequence[Chunk]) -> xr.Dataset:
        """Assemble the Dataset; for a Zarr store write it atomically and drop the parts."""
        ds = assemble(self.grid, chunks, self.load)
        if self.path is None:
            return ds
        tmp = self.path.with_name(f"{self.path.name}.tmp-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        with warnings.catch_warnings():  # zarr 3: v3 string dtype / consolidated metadata notices
            warnings.simplefilter("ignore", UserWarning)
            warnings.simplefilter("ignore", FutureWarning)
            ds.to_zarr(tmp, mode="w")
        _fsync_tree(tmp)
        os.replace(tmp, self.path)
        _fsync_dir(self.path.parent)
        shutil.rmtree(self.parts, ignore_errors=True)
        return ds

    def open(self) -> xr.Dataset:
        """The finished store's Dataset (in memory); leftovers of its run are removed."""
        if (self.parts / "manifest.json").exists():
            with contextlib.suppress(ScenarioError):
                self._check(self._read_manifest(), "")
                shutil.rmtree(self.parts, ignore_errors=True)
        for stale in self.path.parent.glob(f"{self.path.name}.tmp-*"):
            shutil.rmtree(stale, ignore_errors=True)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            warnings.simplefilter("ignore", FutureWarning)
            with xr.open_dataset(self.path, engine="zarr") as ds:
                return ds.load()


@contextlib.contextmanager
def temporary_store(grid: Grid) -> Iterator[ResultStore]:
    """A scratch store in a temporary folder (``.nc`` output or no output)."""
    with tempfile.TemporaryDirectory(prefix="navtrade-sweep-") as folder:
        yield ResultStore(None, grid, parts=Path(folder) / "parts")
