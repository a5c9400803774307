"""Sweeps cut into chunks and run in-process (``local``) or on dask.distributed (``dask``).

A chunk is a batch of cells that share their free-INS inputs times a range of runs,
sized from a cost model so that it takes about :data:`TARGET_CHUNK_S` seconds. The
plan depends only on the grid and the target (never on the executor or the number
of workers), so a resumed sweep finds the same chunks. Every run's numbers depend
only on the seed, the noise source and the run index (:mod:`navtrade.sensors.noise`),
so per-run statistics are bit-identical whatever the chunking, the executor or the
order of completion; see ``docs/scale-out.md``.

dask is imported only inside the dask executor: the core needs no ``distributed``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import xarray as xr

from navtrade.analysis.metrics import RunStats
from navtrade.config import Scenario, ScenarioError
from navtrade.experiments import montecarlo as mc
from navtrade.experiments.sweep import Cell, Grid, cell_stats

EXECUTORS = ("local", "dask")
TARGET_CHUNK_S = 2.0
CONFIRM_ABOVE_S = 30 * 60  # a grid estimated above this (one core) needs --yes
CONFIRM_ABOVE_CELLS = 100_000  # ... and so does one above this many cells (checked before building it)
# Cost model, CPU seconds per run on one core of the 2-core development machine
# (process time, paper flight: 10 000 IMU samples at 10 Hz, 10 000 output samples):
# free INS incl. IMU draws 11.5 ms, mems 0.03 ms, mems+sm 0.45 ms, vn+mems+sm 0.4-0.8 ms
# (0.8 at a 1 s SM interval), eskf 21 ms; 0.08 ms per cell and chunk besides.
INS_S_PER_IMU_SAMPLE = 1.15e-6
FUSION_S_PER_SAMPLE = {"mems": 3e-9, "mems+sm": 4.5e-8, "vn+mems+sm": 5e-8}
ESKF_S_PER_IMU_SAMPLE = 2.1e-6
CELL_OVERHEAD_S = 1e-4  # per cell and chunk (set-up, statistics)
# A batch's filters must fit the gain-sequence cache (fusion.linear.gain_sequence, 256
# entries, up to ~2 per cell): beyond it every chunk recomputes them (3x slower measured).
MAX_BATCH_CELLS = 100
CONNECT_TIMEOUT_S = 15  # to an existing --scheduler
FIELDS = tuple(RunStats.__dataclass_fields__)

Progress = Callable[[float], None]


@dataclass(frozen=True)
class Chunk:
    """Runs ``[start, stop)`` of the cells ``cells`` (indices into ``grid.cells``)."""

    id: int
    cells: tuple[int, ...]
    start: int
    stop: int
    cost_s: float


def grid_cells(axes: dict[str, list], models: Sequence[str] | None) -> int:
    """Number of cells of ``axes`` x ``models``, without building them."""
    return math.prod(len(v) for v in axes.values()) * max(1, len(models or ()))


def run_cost_s(scenario: Scenario) -> tuple[float, float]:
    """(free-INS, fusion) estimated seconds per run of one cell."""
    imu_samples = scenario.trajectory.duration_s * scenario.imu.rate_hz
    samples = scenario.trajectory.duration_s / scenario.trajectory.step_s
    if scenario.fusion.model == "eskf":
        return 0.0, ESKF_S_PER_IMU_SAMPLE * imu_samples
    return INS_S_PER_IMU_SAMPLE * imu_samples, FUSION_S_PER_SAMPLE[scenario.fusion.model] * samples


def plan(grid: Grid, target_s: float = TARGET_CHUNK_S) -> list[Chunk]:
    """Chunks of ``grid``: cells sharing free-INS inputs x run ranges, ~``target_s`` each.

    A chunk costs ``runs x (INS + its cells' fusion) + cells x CELL_OVERHEAD_S``. Per
    group of cells with the same free-INS inputs, preferably all cells go into every
    chunk and the runs are cut into equal ranges that fit the target: the INS of a
    run is then computed exactly once, whatever the executor. Only when even a few
    runs of all cells exceed the target, or the group has more than
    :data:`MAX_BATCH_CELLS` cells, are the cells split into batches, with ranges wide
    enough to amortize the per-cell overhead and narrow enough to keep the repeated
    INS share small (the INS cache usually avoids the repeat). Chunks are ordered
    batch by batch, so that the per-process caches (INS of the run ranges, gain
    sequences of the batch's filters) are reused. Deterministic in (grid, target_s).
    """
    if not (target_s > 0 and math.isfinite(target_s)):
        raise ScenarioError(f"chunk target = {target_s}: must be a finite number of seconds > 0")
    groups: dict[str, list[int]] = {}
    for i, cell in enumerate(grid.cells):
        groups.setdefault(mc.ins_key(cell.scenario), []).append(i)
    chunks: list[Chunk] = []
    for members in groups.values():
        runs = grid.cells[members[0]].scenario.montecarlo.runs
        costs = [run_cost_s(grid.cells[i].scenario) for i in members]
        ins_s = max(c[0] for c in costs)
        fusion_of = {i: c[1] for i, c in zip(members, costs)}
        # batched width: per-cell overhead <= 10 % of a cell's work, repeated INS <= 10 % of a chunk
        mean_fusion = max(sum(fusion_of.values()) / len(members), 1e-12)
        narrow = max(1, int(0.1 * target_s / ins_s)) if ins_s > 0 else runs
        batched_width = min(runs, max(1, min(math.ceil(10 * CELL_OVERHEAD_S / mean_fusion), narrow)))
        parts = math.ceil(len(members) / MAX_BATCH_CELLS)
        size = math.ceil(len(members) / parts)
        for part in (members[k : k + size] for k in range(0, len(members), size)):
            fusion_s = sum(fusion_of[i] for i in part)
            overhead_s = len(part) * CELL_OVERHEAD_S
            whole_width = int((target_s - overhead_s) / (ins_s + fusion_s)) if target_s > overhead_s else 0
            if whole_width >= batched_width:
                width, batches = min(runs, whole_width), [part]
            else:
                width, batches = batched_width, [[]]
                room, used = target_s - width * ins_s, 0.0
                for i in part:
                    need = CELL_OVERHEAD_S + width * fusion_of[i]
                    if batches[-1] and used + need > room:
                        batches.append([])
                        used = 0.0
                    batches[-1].append(i)
                    used += need
            width = math.ceil(runs / math.ceil(runs / width))  # equal ranges
            for batch in batches:
                for start in range(0, runs, width):
                    stop = min(start + width, runs)
                    cost = (stop - start) * (ins_s + sum(fusion_of[i] for i in batch)) + len(batch) * CELL_OVERHEAD_S
                    chunks.append(Chunk(len(chunks), tuple(batch), start, stop, cost))
    return chunks


def estimate_s(chunks: Iterable[Chunk]) -> float:
    """Estimated single-core seconds of the chunks."""
    return float(sum(c.cost_s for c in chunks))


def plan_digest(chunks: Sequence[Chunk]) -> str:
    """A fingerprint of the chunk layout (a store only reuses chunks of the same plan)."""
    text = json.dumps([[list(c.cells), c.start, c.stop] for c in chunks], separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _stack(stats: list[RunStats]) -> dict[str, np.ndarray]:
    return {f: np.stack([getattr(s, f) for s in stats]) for f in FIELDS}


def chunk_stats(cells: Sequence[Cell], start: int, stop: int) -> dict[str, np.ndarray]:
    """Per-run statistics of ``cells`` for runs ``[start, stop)``: field -> (cells, runs)."""
    return _stack(cell_stats(cells, (start, stop)))


def compute_chunk(scenarios_json: list[str], start: int, stop: int) -> dict[str, np.ndarray]:
    """What a dask worker runs: scenarios travel as JSON (exact float round trip)."""
    scenarios = [Scenario.model_validate_json(s) for s in scenarios_json]
    cells = [Cell((), sc.fusion.model, sc) for sc in scenarios]
    return chunk_stats(cells, start, stop)


OnResult = Callable[[Chunk, dict[str, np.ndarray]], None]


def run_local(grid: Grid, chunks: Iterable[Chunk], on_result: OnResult) -> None:
    """Run chunks one after another in this process."""
    for chunk in chunks:
        on_result(chunk, chunk_stats([grid.cells[i] for i in chunk.cells], chunk.start, chunk.stop))


def run_dask(
    grid: Grid,
    chunks: Iterable[Chunk],
    on_result: OnResult,
    scheduler: str | None = None,
    workers: int | None = None,
    retries: int = 3,
    log: Callable[[str], None] | None = None,
) -> None:
    """Run chunks on dask.distributed: an existing scheduler or an embedded ``LocalCluster``.

    At most two chunks per worker thread are in flight (driver memory does not grow
    with the grid). A chunk lost with a worker is rescheduled by the scheduler, a
    chunk that fails is retried up to ``retries`` times; its result is the same.
    """
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise ScenarioError(
            "--executor dask: needs dask.distributed (pip install 'navtrade[distributed]')"
        ) from None
    if workers is not None and workers < 1:
        raise ScenarioError(f"--workers {workers}: must be >= 1")
    with contextlib.ExitStack() as stack:
        started = time.perf_counter()
        if scheduler:
            try:
                client = stack.enter_context(Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s"))
            except (OSError, TimeoutError, ValueError) as err:
                raise ScenarioError(f"--scheduler {scheduler}: cannot connect ({err})") from None
        else:
            import dask

            # distributed sets MALLOC_TRIM_THRESHOLD_=65536 for nanny workers; any value disables
            # glibc's dynamic mmap threshold, so every large numpy temporary is page-faulted anew
            # (10x the page faults, 2.3x the chunk time measured here): leave glibc's default.
            unset = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}
            with dask.config.set(unset):
                cluster = LocalCluster(
                    n_workers=workers or os.cpu_count() or 1,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address="127.0.0.1:0",
                    silence_logs=logging.ERROR,
                )
            stack.enter_context(cluster)
            client = stack.enter_context(Client(cluster))
        threads = max(1, sum(client.nthreads().values()))
        if log:
            log(f"dask: {len(client.nthreads())} workers, {threads} threads ready in {time.perf_counter() - started:.1f} s")
        token = uuid.uuid4().hex[:12]
        pending = iter(chunks)
        running: dict[str, tuple[Chunk, int]] = {}
        done = as_completed()

        def submit(chunk: Chunk, attempt: int = 0) -> None:
            payload = [grid.cells[i].scenario.model_dump_json() for i in chunk.cells]
            future = client.submit(
                compute_chunk, payload, chunk.start, chunk.stop,
                key=f"navtrade-chunk-{token}-{chunk.id}-{attempt}", retries=retries, pure=False,
            )
            running[future.key] = (chunk, attempt)
            done.add(future)

        def submit_next() -> None:
            chunk = next(pending, None)
            if chunk is not None:
                submit(chunk)

        for _ in range(2 * threads):
            submit_next()
        for future in done:
            chunk, attempt = running.pop(future.key)
            if future.status != "finished":
                try:
                    err = future.exception()
                except Exception as cancelled:  # e.g. CancelledError after a scheduler restart
                    err = cancelled
                future.release()
                if attempt >= retries:
                    raise RuntimeError(f"chunk {chunk.id} failed {attempt + 1} times: {err!r}") from err
                submit(chunk, attempt + 1)  # e.g. KilledWorker after repeated worker losses
                continue
            result = future.result()
            future.release()
            on_result(chunk, result)
            submit_next()


def run(
    grid: Grid,
    out: str | os.PathLike | None = None,
    executor: str = "local",
    scheduler: str | None = None,
    workers: int | None = None,
    target_s: float = TARGET_CHUNK_S,
    progress: Progress | None = None,
    log: Callable[[str], None] | None = None,
) -> xr.Dataset:
    """Run the sweep and return its Dataset; with ``out`` = ``*.zarr``, resumably.

    ``progress(cells)`` receives completed (fractions of) cells, total ``len(grid.cells)``.
    With a Zarr ``out`` the finished chunks are persisted as they complete and a rerun
    computes only the missing ones (:mod:`navtrade.experiments.store`).
    """
    from navtrade.experiments import store as stores

    if executor not in EXECUTORS:
        raise ScenarioError(f"--executor {executor!r}: must be one of {', '.join(EXECUTORS)}")
    if executor == "local" and (scheduler or workers):
        raise ScenarioError("--scheduler/--workers: only with --executor dask")
    log = log or (lambda message: None)
    with contextlib.ExitStack() as stack:
        if out is not None and str(out).endswith(".zarr"):
            store = stores.ResultStore(out, grid)
        else:
            store = stack.enter_context(stores.temporary_store(grid))
        if store.complete:
            log(f"{out}: already complete, nothing to compute")
            if progress:
                progress(len(grid.cells))
            return store.open()
        chunks = plan(grid, store.target_s or target_s)
        finished = store.begin(chunks, store.target_s or target_s)
        todo = [c for c in chunks if c.id not in finished]
        if out is not None and finished:
            log(f"{out}: resuming, {len(finished)} of {len(chunks)} chunks done, computing {len(todo)}")
        else:
            log(f"sweep: {len(grid.cells)} cells in {len(chunks)} chunks, computing {len(todo)}")

        def advance(chunk: Chunk) -> None:
            if progress:
                runs = grid.cells[chunk.cells[0]].scenario.montecarlo.runs
                progress(len(chunk.cells) * (chunk.stop - chunk.start) / runs)

        for chunk in chunks:
            if chunk.id in finished:
                advance(chunk)

        def on_result(chunk: Chunk, stats: dict[str, np.ndarray]) -> None:
            store.save(chunk, stats)
            advance(chunk)

        if executor == "local":
            run_local(grid, todo, on_result)
        elif todo:
            run_dask(grid, todo, on_result, scheduler=scheduler, workers=workers, log=log)
        return store.finish(chunks)
