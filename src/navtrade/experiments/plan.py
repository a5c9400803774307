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
# The cost model: CPU seconds per unit of work on one core of the development machine
# (process time, compiled INS; paper flight: 10 000 IMU samples at 10 Hz, 10 000 output
# samples). Every estimate is a count of these units (:class:`Work`) priced here, so a
# recalibration is one step: ``python bench/bench_estimate.py --calibrate`` measures every
# benchmark case in a fresh process, fits this table and prints it to paste here
# (docs/scale-out.md, "Calibration").
UNIT_COST_S = {
    "ins_run_imu_sample": 1.1e-7,  # free INS, per run and IMU sample
    # each free-INS call (one per chunk) walks the whole truth flight once whatever its runs:
    # with one run per chunk it is about the INS of that run (the 3-37x under-estimate)
    "ins_call_imu_sample": 6.1e-8,
    # one run's random stream (a SeedSequence child and a Generator), whatever the flight:
    # it dominates short flights
    "stream_run": 1.8e-5,
    "fusion_run_sample:mems": 1.4e-9,  # per run and output sample, by model
    "fusion_run_sample:mems+sm": 2.5e-9,
    # the SM filter on the VO stage's output (the fit of the cases; mems+sm's fused pass with
    # its statistics is cheaper)
    "fusion_run_sample:vn+mems+sm": 1.5e-8,
    # the VO stage (filter 1 of vn+mems+sm), per run and output sample, shared by the cells
    # of a chunk with the same VO settings (cached with the INS)
    "vo_stage_run_sample": 2.1e-9,
    "eskf_run_imu_sample": 5.1e-7,  # ESKF propagation, per run and IMU sample
    "eskf_run_event": 4.5e-6,  # ESKF update, per run and event (a VO epoch or an SM fix)
    "eskf_call_event": 4.1e-6,  # an event's vectorized update, per ESKF call (chunk of runs)
    "cell": 5.9e-6,  # per cell and chunk (set-up, statistics)
    "chunk": 4.6e-3,  # per chunk whatever its size (set-up, statistics, the store's part)
    # fixed costs, once per process (cached; see fixed_work):
    "filter_setup": 6.6e-4,  # Van Loan discretization of one filter (scipy expm)
    "filter_epoch": 7.3e-6,  # one covariance update of a gain sequence
    "eskf_pass_imu_sample": 2.9e-5,  # the ESKF covariance pass, per IMU sample
    "eskf_pass_event": 1.9e-5,  # ... and per event
    "truth_imu_sample": 6.4e-6,  # the paper flight's truth in a fresh process: 0.03-0.09 s CPU (its first attitude chain)
}
STREAMS_PER_RUN = {"mems": 0, "mems+sm": 1, "vn+mems+sm": 3, "eskf": 3}  # SM; VO, baro and SM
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


class Work(dict):
    """Units of work (keys of :data:`UNIT_COST_S`) and their counts; ``+`` adds, ``*`` scales."""

    def __add__(self, other: dict) -> Work:
        out = Work(self)
        for unit, count in other.items():
            out[unit] = out.get(unit, 0.0) + count
        return out

    def __mul__(self, factor: float) -> Work:
        return Work({unit: count * factor for unit, count in self.items()})

    __rmul__ = __mul__

    @property
    def seconds(self) -> float:
        """The estimated single-core seconds of this work."""
        return float(sum(UNIT_COST_S[unit] * count for unit, count in self.items()))


def epochs(scenario: Scenario) -> tuple[int, int]:
    """(VO, SM) observation epochs of one flight: none of VO with ``vo.enabled = false``."""
    duration = scenario.trajectory.duration_s
    vo = int(duration / scenario.vo.period_s) if scenario.vo.enabled else 0
    return vo, int(duration / scenario.sm.interval_s)


def run_work(scenario: Scenario) -> tuple[Work, Work]:
    """(free-INS, fusion) work of one run of one cell."""
    imu_samples = scenario.trajectory.duration_s * scenario.imu.rate_hz
    samples = scenario.trajectory.duration_s / scenario.trajectory.step_s
    model = scenario.fusion.model
    streams = Work(stream_run=STREAMS_PER_RUN[model])
    if model == "eskf":
        events = sum(epochs(scenario))
        return Work(), Work(eskf_run_imu_sample=imu_samples, eskf_run_event=events, stream_run=2) + streams
    ins = Work(ins_run_imu_sample=imu_samples, stream_run=2)  # gyro and accelerometer draws
    return ins, Work({f"fusion_run_sample:{model}": samples}) + streams


def call_work(scenario: Scenario) -> Work:
    """Work of each call over a chunk of runs whatever its run count: the free INS's walk
    over the flight, or the ESKF's per-event updates (vectorized over the runs)."""
    if scenario.fusion.model == "eskf":
        return Work(eskf_call_event=sum(epochs(scenario)))
    return Work(ins_call_imu_sample=scenario.trajectory.duration_s * scenario.imu.rate_hz)


def vo_stage_work(scenario: Scenario) -> Work:
    """The VO stage of one run of a ``vn+mems+sm`` cell (none for the other models)."""
    if scenario.fusion.model != "vn+mems+sm":
        return Work()
    return Work(vo_stage_run_sample=scenario.trajectory.duration_s / scenario.trajectory.step_s)


CellWork = tuple[Scenario, Work, Work]
"""A cell's scenario and the (free-INS, fusion) work of one of its runs (:func:`run_work`)."""


def _chunk_work(cells: Sequence[CellWork], runs: int) -> Work:
    """A chunk: ``runs`` runs of each cell's fusion, of the INS they share (one INS call) and
    of each VO setting's VO stage, one call per ESKF cell, the cells' and the chunk's overhead."""
    work = Work(cell=len(cells), chunk=1)
    vo_stages = {}
    for scenario, _, fusion in cells:
        work = work + fusion * runs + (call_work(scenario) if scenario.fusion.model == "eskf" else Work())
        vo_stages[scenario.vo, scenario.baro, scenario.fusion] = vo_stage_work(scenario)
    for stage in vo_stages.values():
        work = work + stage * runs
    with_ins = [(scenario, ins) for scenario, ins, _ in cells if ins]
    return work + with_ins[0][1] * runs + call_work(with_ins[0][0]) if with_ins else work


def plan(grid: Grid, target_s: float = TARGET_CHUNK_S) -> list[Chunk]:
    """Chunks of ``grid``: cells sharing free-INS inputs x run ranges, ~``target_s`` each.

    A chunk costs ``runs x (INS + its cells' fusion) + cells x cell overhead`` plus its
    call (:func:`_chunk_work`). Per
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
    cell_s = UNIT_COST_S["cell"]
    chunks: list[Chunk] = []
    for members, works in _groups(grid):
        runs = grid.cells[members[0]].scenario.montecarlo.runs
        ins_s = max(ins.seconds for _, ins, _ in works.values())
        fusion_s_of = {i: w[2].seconds for i, w in works.items()}
        # batched width: per-cell overhead <= 10 % of a cell's work, repeated INS <= 10 % of a chunk
        mean_fusion = max(sum(fusion_s_of.values()) / len(members), 1e-12)
        narrow = max(1, int(0.1 * target_s / ins_s)) if ins_s > 0 else runs
        batched_width = min(runs, max(1, min(math.ceil(10 * cell_s / mean_fusion), narrow)))
        parts = math.ceil(len(members) / MAX_BATCH_CELLS)
        size = math.ceil(len(members) / parts)
        for part in (members[k : k + size] for k in range(0, len(members), size)):
            fusion_s = sum(fusion_s_of[i] for i in part)
            overhead_s = len(part) * cell_s
            whole_width = int((target_s - overhead_s) / (ins_s + fusion_s)) if target_s > overhead_s else 0
            if whole_width >= batched_width:
                width, batches = min(runs, whole_width), [part]
            else:
                width, batches = batched_width, [[]]
                room, used = target_s - width * ins_s, 0.0
                for i in part:
                    need = cell_s + width * fusion_s_of[i]
                    if batches[-1] and used + need > room:
                        batches.append([])
                        used = 0.0
                    batches[-1].append(i)
                    used += need
            width = math.ceil(runs / math.ceil(runs / width))  # equal ranges
            for batch in batches:
                for start in range(0, runs, width):
                    stop = min(start + width, runs)
                    cost = _chunk_work([works[i] for i in batch], stop - start).seconds
                    chunks.append(Chunk(len(chunks), tuple(batch), start, stop, cost))
    return chunks


def _groups(grid: Grid) -> list[tuple[list[int], dict[int, CellWork]]]:
    """Per group of cells sharing free-INS inputs: its cells and their :data:`CellWork`."""
    groups: dict[str, list[int]] = {}
    for i, cell in enumerate(grid.cells):
        groups.setdefault(mc.ins_key(cell.scenario), []).append(i)
    return [(members, {i: (grid.cells[i].scenario, *run_work(grid.cells[i].scenario)) for i in members})
            for members in groups.values()]


def estimate_s(chunks: Iterable[Chunk]) -> float:
    """Estimated single-core seconds of the chunks' runs (see :func:`grid_estimate_s`)."""
    return float(sum(c.cost_s for c in chunks))


def filter_work(scenario: Scenario) -> Work:
    """One cell's own filter: the SM filter's gain sequence (a Van Loan discretization plus
    one covariance update per SM epoch), or the ESKF's covariance pass."""
    model = scenario.fusion.model
    if model == "eskf":
        imu_samples = scenario.trajectory.duration_s * scenario.imu.rate_hz
        return Work(eskf_pass_imu_sample=imu_samples, eskf_pass_event=sum(epochs(scenario)))
    return Work() if model == "mems" else Work(filter_setup=1, filter_epoch=epochs(scenario)[1])


def fixed_work(scenarios: Iterable[Scenario], filters: bool = True) -> Work:
    """Work paid once per distinct filter or truth, whatever the run count.

    Each cell needs its filter (:func:`filter_work`; gain sequences are cached, so cells
    differing only in the INS share them); a ``vn+mems+sm`` cell also needs the VO
    filters, shared by the cells with the same VO settings; each trajectory its truth.
    With a few runs per cell these dominate (they are what made one-cell chunks 3-37x
    dearer than the per-run model alone said). ``filters=False``: the truth and VO
    filters only (a caller counting each evaluation's own filter).
    """
    work, seen = Work(), set()
    for sc in scenarios:
        duration = sc.trajectory.duration_s
        truth_key = (sc.trajectory.model_dump_json(), sc.imu.rate_hz)
        if truth_key not in seen:
            seen.add(truth_key)
            work = work + Work(truth_imu_sample=duration * sc.imu.rate_hz)
        model = sc.fusion.model
        filter_key = (model, sc.sm.model_dump_json(), sc.fusion.model_dump_json(), sc.trajectory.step_s, duration)
        if model == "eskf":
            filter_key += (sc.model_dump_json(exclude={"montecarlo", "name"}),)  # the pass depends on every key
        if filters and filter_key not in seen:
            seen.add(filter_key)
            work = work + filter_work(sc)
        if model == "vn+mems+sm":
            vo_key = ("vo", sc.vo.model_dump_json(), sc.baro.model_dump_json(), sc.fusion.model_dump_json(), duration)
            if vo_key not in seen:
                seen.add(vo_key)
                work = work + Work(filter_setup=2, filter_epoch=2 * epochs(sc)[0])
    return work


def grid_work(grid: Grid, chunks: Iterable[Chunk]) -> Work:
    """The work of a sweep: its chunks plus its fixed work."""
    work = fixed_work(cell.scenario for cell in grid.cells)
    works = {i: w for _, group in _groups(grid) for i, w in group.items()}
    for chunk in chunks:
        work = work + _chunk_work([works[i] for i in chunk.cells], chunk.stop - chunk.start)
    return work


def grid_estimate_s(grid: Grid, chunks: Iterable[Chunk]) -> float:
    """Estimated single-core seconds of a sweep: its chunks plus its fixed costs."""
    return grid_work(grid, chunks).seconds


def calls_work(scenario: Scenario, runs: int | None = None) -> Work:
    """The calls over the chunks of ``runs`` runs of one scenario (:func:`call_work`, one per chunk)."""
    runs = scenario.montecarlo.runs if runs is None else runs
    return call_work(scenario) * math.ceil(runs / mc.chunk_size(scenario))


def scenario_work(scenario: Scenario, runs: int | None = None) -> Work:
    """The work of ``runs`` (default ``montecarlo.runs``) runs of one scenario."""
    runs = scenario.montecarlo.runs if runs is None else runs
    ins, fusion = run_work(scenario)
    return (ins + fusion + vo_stage_work(scenario)) * runs + calls_work(scenario, runs) + fixed_work([scenario])


def scenario_cost_s(scenario: Scenario, runs: int | None = None) -> float:
    """Estimated single-core seconds of ``runs`` (default ``montecarlo.runs``) runs of one scenario."""
    return scenario_work(scenario, runs).seconds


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


