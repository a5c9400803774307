"""The chunk plan of a sweep and its cost model (below both the executors and the store).

A chunk is a batch of cells that share their free-INS inputs times a range of runs,
sized from a cost model so that it takes about :data:`TARGET_CHUNK_S` seconds. The
plan depends only on the grid and the target (never on the executor or the number
of workers), so a resumed sweep finds the same chunks. The same cost model gates
every command (:func:`cost_gate`): above :data:`CONFIRM_ABOVE_S` it needs ``--yes``.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from navtrade.analysis.metrics import RunStats
from navtrade.config import Scenario
from navtrade.errors import ScenarioError
from navtrade.experiments import montecarlo as mc
from navtrade.experiments.sweep import Grid

TARGET_CHUNK_S = 2.0
CONFIRM_ABOVE_S = 30 * 60  # a grid estimated above this (one core) needs --yes
CONFIRM_ABOVE_CELLS = 100_000  # ... and so does one above this many cells (checked before building it)
# Cost model, CPU seconds on one core of the 2-core development machine (process time,
# compiled INS; paper flight: 10 000 IMU samples at 10 Hz, 10 000 output samples), fitted
# on bench/bench_estimate.py: free INS 3.4 ms per run, mems+sm 0.45 ms, vn+mems+sm
# 0.5 ms, eskf 6 ms per run plus 0.65 s for its covariance pass; 0.1 ms per cell and chunk.
INS_S_PER_IMU_SAMPLE = 3.4e-7
FUSION_S_PER_SAMPLE = {"mems": 3e-9, "mems+sm": 4.5e-8, "vn+mems+sm": 5e-8}
# the ESKF's 6 ms: 28 % propagation, the rest its 1000 VO + baro updates (a run without VO,
# vo.enabled = false, measured 0.28 of one with it)
ESKF_S_PER_IMU_SAMPLE = 1.7e-7
ESKF_S_PER_VO_EPOCH = 4.3e-6
CELL_OVERHEAD_S = 1e-4  # per cell and chunk (set-up, statistics)
# Setting up one run's random stream (noise.generator: a SeedSequence child and a Generator)
# costs ~0.015 ms whatever the flight: it dominates short flights.
STREAM_S_PER_RUN = 1.5e-5
# Each free-INS call (one per chunk) walks the whole truth flight once whatever its runs:
# with one run per chunk it is about the INS of that run (the 3-37x under-estimate).
INS_CALL_S_PER_IMU_SAMPLE = 3e-7
CHUNK_OVERHEAD_S = 2e-3  # per chunk whatever its size (set-up, statistics, the store's part)
STREAMS_PER_RUN = {"mems": 0, "mems+sm": 1, "vn+mems+sm": 3, "eskf": 3}  # SM; VO, baro and SM
# Fixed costs, once per process (cached), measured the same way (see fixed_cost_s):
FILTER_SETUP_S = 6e-3  # Van Loan discretization of one filter (scipy expm)
FILTER_EPOCH_S = 4e-5  # one covariance update of a gain sequence
ESKF_SCHEDULE_S_PER_IMU_SAMPLE = 6.5e-5  # the ESKF covariance pass
TRUTH_S_PER_IMU_SAMPLE = 2e-6
# A batch's filters must fit the gain-sequence cache (fusion.linear.gain_sequence, 256
# entries, up to ~2 per cell): beyond it every chunk recomputes them (3x slower measured).
MAX_BATCH_CELLS = 100
FIELDS = tuple(RunStats.__dataclass_fields__)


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
    model = scenario.fusion.model
    streams = STREAMS_PER_RUN[model]
    if model == "eskf":
        vo_epochs = scenario.trajectory.duration_s / scenario.vo.period_s if scenario.vo.enabled else 0.0
        return 0.0, ESKF_S_PER_IMU_SAMPLE * imu_samples + ESKF_S_PER_VO_EPOCH * vo_epochs + (2 + streams) * STREAM_S_PER_RUN
    ins_s = INS_S_PER_IMU_SAMPLE * imu_samples + 2 * STREAM_S_PER_RUN  # gyro and accelerometer draws
    return ins_s, FUSION_S_PER_SAMPLE[model] * samples + streams * STREAM_S_PER_RUN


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
        first = grid.cells[members[0]].scenario
        imu_samples = first.trajectory.duration_s * first.imu.rate_hz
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
                    cost += CHUNK_OVERHEAD_S + (INS_CALL_S_PER_IMU_SAMPLE * imu_samples if ins_s > 0 else 0.0)
                    chunks.append(Chunk(len(chunks), tuple(batch), start, stop, cost))
    return chunks


def estimate_s(chunks: Iterable[Chunk]) -> float:
    """Estimated single-core seconds of the chunks' runs (see :func:`grid_estimate_s`)."""
    return float(sum(c.cost_s for c in chunks))


def filter_cost_s(scenario: Scenario) -> float:
    """Seconds of one cell's own filter: the SM filter's gain sequence (a Van Loan
    discretization plus one covariance update per SM epoch), or the ESKF's covariance pass."""
    duration = scenario.trajectory.duration_s
    model = scenario.fusion.model
    if model == "eskf":
        return ESKF_SCHEDULE_S_PER_IMU_SAMPLE * duration * scenario.imu.rate_hz
    return 0.0 if model == "mems" else FILTER_SETUP_S + FILTER_EPOCH_S * duration / scenario.sm.interval_s


def fixed_cost_s(scenarios: Iterable[Scenario], filters: bool = True) -> float:
    """Seconds paid once per distinct filter or truth, whatever the run count.

    Each cell needs its filter (:func:`filter_cost_s`; gain sequences are cached, so cells
    differing only in the INS share them); a ``vn+mems+sm`` cell also needs the VO
    filters, shared by the cells with the same VO settings; each trajectory its truth.
    With a few runs per cell these dominate (they are what made one-cell chunks 3-37x
    dearer than the per-run model alone said). ``filters=False``: the truth and VO
    filters only (a caller counting each evaluation's own filter).
    """
    cost, seen = 0.0, set()
    for sc in scenarios:
        duration = sc.trajectory.duration_s
        truth_key = (sc.trajectory.model_dump_json(), sc.imu.rate_hz)
        if truth_key not in seen:
            seen.add(truth_key)
            cost += TRUTH_S_PER_IMU_SAMPLE * duration * sc.imu.rate_hz
        model = sc.fusion.model
        filter_key = (model, sc.sm.model_dump_json(), sc.fusion.model_dump_json(), sc.trajectory.step_s, duration)
        if model == "eskf":
            filter_key += (sc.model_dump_json(exclude={"montecarlo", "name"}),)  # the pass depends on every key
        if filters and filter_key not in seen:
            seen.add(filter_key)
            cost += filter_cost_s(sc)
        if model == "vn+mems+sm":
            vo_key = ("vo", sc.vo.model_dump_json(), sc.baro.model_dump_json(), sc.fusion.model_dump_json(), duration)
            if vo_key not in seen:
                seen.add(vo_key)
                cost += 2 * FILTER_SETUP_S + 2 * FILTER_EPOCH_S * duration / sc.vo.period_s
    return cost


def grid_estimate_s(grid: Grid, chunks: Iterable[Chunk]) -> float:
    """Estimated single-core seconds of a sweep: its chunks plus its fixed costs."""
    return estimate_s(chunks) + fixed_cost_s(cell.scenario for cell in grid.cells)


def ins_calls_s(scenario: Scenario, runs: int | None = None) -> float:
    """Seconds of the free-INS calls' walks over the flight: one per chunk of ``runs`` runs."""
    if scenario.fusion.model == "eskf":
        return 0.0
    runs = scenario.montecarlo.runs if runs is None else runs
    calls = math.ceil(runs / mc.chunk_size(scenario))
    return calls * INS_CALL_S_PER_IMU_SAMPLE * scenario.trajectory.duration_s * scenario.imu.rate_hz


def scenario_cost_s(scenario: Scenario, runs: int | None = None) -> float:
    """Estimated single-core seconds of ``runs`` (default ``montecarlo.runs``) runs of one scenario."""
    runs = scenario.montecarlo.runs if runs is None else runs
    ins_s, fusion_s = run_cost_s(scenario)
    return runs * (ins_s + fusion_s) + ins_calls_s(scenario, runs) + fixed_cost_s([scenario])


def cost_gate(estimate_s: float, what: str, yes: bool) -> None:
    """Refuse work estimated above :data:`CONFIRM_ABOVE_S` unless ``yes`` (``--yes``)."""
    if estimate_s > CONFIRM_ABOVE_S and not yes:
        raise ScenarioError(
            f"{what}: estimated {estimate_s / 60:.0f} min on one core (limit {CONFIRM_ABOVE_S / 60:.0f} min): "
            "add --yes to run it"
        )


def plan_digest(chunks: Sequence[Chunk]) -> str:
    """A fingerprint of the chunk layout (a store only reuses chunks of the same plan)."""
    text = json.dumps([[list(c.cells), c.start, c.stop] for c in chunks], separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


