"""Batched Monte Carlo runs of one scenario.

Runs are processed in chunks whose size bounds memory (the IMU errors are drawn per
IMU sample; the INS and the ESKF keep only output samples); inside a chunk everything is
vectorized over runs.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from navtrade import __version__, _threads, ins, trajectory
from navtrade._cache import cached
from navtrade.analysis.metrics import RunStats, summarize
from navtrade.config import Imu, MonteCarlo, Scenario, ScenarioError, Trajectory
from navtrade.fusion import models
from navtrade.sensors import imu as imu_model

if TYPE_CHECKING:
    import xarray as xr

# runs per chunk x IMU samples: ~6 MB per (runs, samples, 3) array (the IMU draws, the
# fusion passes, the ESKF's compiled loop; docs/performance.md, memory). A run's cost does
# not shrink in larger chunks (the ESKF's neither: its loop is compiled), its memory grows.
_IMU_SAMPLES_PER_CHUNK = 250_000
Progress = Callable[[int], None]


def truth_of(scenario: Scenario) -> trajectory.Truth:
    """The (cached) truth trajectory of a scenario at its IMU rate, with the ideal
    increments of its mechanization."""
    return trajectory.truth_at(scenario.trajectory, scenario.imu.rate_hz, scenario.ins.mechanization)


def chunk_size(scenario: Scenario) -> int:
    samples = round(scenario.trajectory.duration_s * scenario.imu.rate_hz)
    return int(np.clip(_IMU_SAMPLES_PER_CHUNK // max(samples, 1), 1, 256))


def run_chunks(runs: int, size: int, start: int = 0) -> Iterator[np.ndarray]:
    for first in range(start, start + runs, size):
        yield np.arange(first, min(first + size, start + runs))


def imu_errors(scenario: Scenario, runs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gyro (rad) and accelerometer (m/s) increment errors, (runs, imu steps, 3)."""
    return _imu_errors(truth_of(scenario), scenario.imu, scenario.montecarlo.seed, runs)


def _imu_errors(truth: trajectory.Truth, imu: Imu, seed: int, runs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return imu_model.increment_errors(imu, truth.delta_theta_b, truth.delta_v_b, truth.imu_step_s, seed, runs)


def _runs_identical(imu: Imu) -> bool:
    terms = imu_model.resolve_terms(imu)
    noiseless = not (terms.gyro_uniform_white_dph or terms.gyro_arw_dpsh or terms.accel_uniform_white_ug
                     or terms.accel_vrw_mpsph or terms.gyro_bias_instability_dph or terms.accel_bias_instability_ug)
    return noiseless and imu.bias_mode == "fixed"


def ins_key(scenario: Scenario) -> tuple[Trajectory, Imu, str, MonteCarlo]:
    """What the free-INS errors of all runs depend on: trajectory, IMU, mechanization, runs and seed."""
    return scenario.trajectory, scenario.imu, scenario.ins.mechanization, scenario.montecarlo


INS_CACHE_BYTES = 256 * 2**20


def ins_position_errors(scenario: Scenario, runs: np.ndarray) -> np.ndarray:
    """Free-INS position errors at the output samples, m, NED, (runs, samples, 3).

    Cached (a few hundred MB at most): root finding and sweeps over SM or filter
    settings evaluate the same INS many times.
    """
    return free_ins_errors(scenario.trajectory, scenario.imu, scenario.ins.mechanization, scenario.montecarlo.seed, runs)


@cached(max_bytes=INS_CACHE_BYTES, per_run=True)
def free_ins_errors(flight: Trajectory, imu: Imu, mechanization: str, seed: int, runs: np.ndarray) -> np.ndarray:
    """Free-INS position errors at the output samples, m, NED, (runs, samples, 3) (cached)."""
    truth = trajectory.truth_at(flight, imu.rate_hz, mechanization)
    computed = runs[:1] if _runs_identical(imu) else runs
    model = imu_model.error_model(imu, truth.imu_step_s, seed, computed)
    errors = ins.model_position_errors_n(truth, model)
    return np.broadcast_to(errors, (len(runs),) + errors.shape[1:]).copy() if len(computed) < len(runs) else errors


@cached(max_bytes=256 * 2**20, per_run=True)
def vo_stage_errors(
    flight: Trajectory, imu: Imu, mechanization: str, seed: int, stage: models.VoStage, runs: np.ndarray
) -> np.ndarray:
    """:func:`models.vo_stage` of the free INS, (runs, samples, 3), m, NED (cached: it does
    not depend on the SM settings that sweeps and root finding vary)."""
    truth = trajectory.truth_at(flight, imu.rate_hz, mechanization)
    track_n = truth.position_n[:: truth.step_ratio]
    return models.vo_stage(stage, free_ins_errors(flight, imu, mechanization, seed, runs), seed, runs, track_n)


def vo_stage_of(scenario: Scenario, runs: np.ndarray) -> np.ndarray | None:
    """The cached filter-1 output of a ``vn+mems+sm`` scenario (None for the other models)."""
    if scenario.fusion.model != "vn+mems+sm":
        return None
    truth = truth_of(scenario)
    stage = models.VoStage.of(scenario.trajectory.step_s, scenario.vo, scenario.baro, scenario.fusion,
                              truth.position_n[:: truth.step_ratio])
    return vo_stage_errors(scenario.trajectory, scenario.imu, scenario.ins.mechanization, scenario.montecarlo.seed,
                           stage, runs)


def position_errors(scenario: Scenario, runs: np.ndarray, ins_errors_n: np.ndarray | None = None,
                    fix_records: list | None = None, cached: bool = True) -> np.ndarray:
    """Navigation position errors of the scenario's fusion model, m, NED, (runs, samples, 3).

    ``ins_errors_n`` may pass this scenario's free-INS errors already computed for
    these runs (sweeps reuse them across cells that differ only in SM or filter settings).
    With ``sm.source = "images"`` (scene matching in the loop, :mod:`navtrade.scenematch.inloop`)
    ``fix_records``, when given, receives each batch's per-fix table.
    ``cached=False`` keeps nothing (a single pass over all runs, as ``navtrade run``,
    would only fill the caches with chunks it never reads again), and draws only the SM
    fixes' random numbers where that is cheaper.
    """
    if scenario.sm.source == "images" and scenario.fusion.model != "mems":
        from navtrade.scenematch import inloop

        return inloop.position_errors(scenario, runs, fix_records)
    if scenario.fusion.model == "eskf":
        from navtrade.fusion import eskf

        return eskf.position_errors(scenario, truth_of(scenario), runs, shared_draws=cached)
    return models.fuse(scenario, **_fusion_inputs(scenario, runs, ins_errors_n, cached))


def _fusion_inputs(scenario: Scenario, runs: np.ndarray, ins_errors_n: np.ndarray | None, cached: bool) -> dict:
    """The keyword arguments of :func:`models.fuse` and :func:`models.fused_statistics`:
    free-INS errors, runs, the cached VO stage (``vn+mems+sm``), the true track and whether
    the draws are shared (see :func:`position_errors`)."""
    if ins_errors_n is None:
        ins_errors_n = ins_position_errors(scenario, runs) if cached else free_ins_errors.__wrapped__(
            scenario.trajectory, scenario.imu, scenario.ins.mechanization, scenario.montecarlo.seed, runs)
    truth = truth_of(scenario)
    return {"ins_errors_n": ins_errors_n, "runs": runs, "vo_stage_n": vo_stage_of(scenario, runs) if cached else None,
            "track_n": truth.position_n[:: truth.step_ratio], "shared_draws": cached}


def chunk_stats(scenario: Scenario, runs: np.ndarray, ins_errors_n: np.ndarray | None = None) -> RunStats:
    """``RunStats.from_errors(position_errors(scenario, runs, ins_errors_n))``; for the SM
    filters of the linear models on drawn fixes without forming the errors (the filter and
    the statistics of a run are one compiled pass: :func:`models.fused_statistics`)."""
    if scenario.fusion.model in ("mems+sm", "vn+mems+sm") and scenario.sm.source != "images":
        return RunStats.from_array(models.fused_statistics(scenario, **_fusion_inputs(scenario, runs, ins_errors_n, True)))
    return RunStats.from_errors(position_errors(scenario, runs, ins_errors_n))


def run_stats(scenario: Scenario, progress: Progress | None = None) -> RunStats:
    """Per-run statistics of all ``montecarlo.runs`` runs, chunk by chunk."""
    parts = []
    for runs in run_chunks(scenario.montecarlo.runs, chunk_size(scenario)):
        parts.append(chunk_stats(scenario, runs))
        if progress:
            progress(len(runs))
    return RunStats.concat(parts)


def evaluate(scenario: Scenario, progress: Progress | None = None) -> dict[str, float]:
    """Metrics of the scenario (see :mod:`navtrade.analysis.metrics`), memory bounded."""
    return summarize(run_stats(scenario, progress))


@dataclass(frozen=True)
class PositionBounds:
    """Expected position error and its standard deviation per axis, m, NED, (time, 3):
    the 3-sigma bounds are ``mean_n +- 3 sigma_n``.

    ``source`` says where they come from, ``reason`` why they are NaN (else empty).
    """

    mean_n: np.ndarray
    sigma_n: np.ndarray
    source: str
    reason: str = ""


def position_bounds(scenario: Scenario) -> PositionBounds:
    """The 3-sigma position bounds of the scenario's fusion model (one array per scenario).

    ``eskf``: the filter's own posterior covariance (:func:`navtrade.fusion.eskf.schedule`),
    about a zero mean (the filter's assumption; its gains are the same for every run).
    ``mems``, ``mems+sm``, ``vn+mems+sm``: the exact mean and covariance of the true error
    from linear covariance analysis (:func:`navtrade.analysis.lincov.moments`), through the
    very gains the runs use. The paper's fixed-gain filters carry a covariance of their own
    tuning model (white acceleration, position random walk), which is not the covariance of
    the INS error they estimate, so it is no bound; lincov's is. For ``vn+mems+sm`` it is the
    covariance at the output of the second (SM) filter with the first filter's VO and baro
    noise propagated through both. ``mems`` has no filter: the free-INS error moments.
    Where lincov does not apply (random SM phase, the innovation gate, SM in the loop, IMU
    terms it does not model) the bounds are NaN and ``reason`` says why.
    """
    samples = len(truth_of(scenario).output_time_s)
    if scenario.fusion.model == "eskf":
        from navtrade.fusion import eskf

        sigma = np.sqrt(np.diagonal(eskf.schedule(scenario).P_position, axis1=1, axis2=2))
        return PositionBounds(np.zeros_like(sigma), sigma, "ESKF posterior covariance P (filter)")
    from navtrade.analysis import lincov

    source = "lincov: exact mean and covariance of the true error"
    try:
        moments = lincov.moments(scenario)
    except ScenarioError as err:
        nan = np.full((samples, 3), np.nan)
        return PositionBounds(nan, nan, source, f"no bound: {err}")
    return PositionBounds(moments.mean_n, np.sqrt(np.diagonal(moments.cov_n, axis1=1, axis2=2)), source)


ENVELOPE_BYTES = 32 * 2**20
"""Most memory the per-time horizontal error quantiles keep (float32, runs x samples):
with 10001 samples (the paper's flight) that is 838 runs; beyond, the quantiles are
those of the first runs that fit (runs are independent, so they are a fair sample; the
5 % and 95 % points of 838 runs are within ~1.5 % of the distribution's). The bound is
part of ``navtrade run``'s memory budget (docs/performance.md)."""
ENVELOPE_QUANTILES = (0.05, 0.5, 0.95)


class _Envelope:
    """Per-time errors of all runs: the exact mean horizontal and absolute errors over every
    run and the horizontal quantiles over the first runs that fit in :data:`ENVELOPE_BYTES`
    (one compiled pass a chunk, :func:`navtrade.analysis._metrics_kernel.envelope_add`)."""

    def __init__(self, samples: int, runs: int):
        self.sum_m = np.zeros(samples)
        self.abs_sum_n = np.zeros((samples, 3))
        self.count = 0
        # (samples, runs): each sample's runs contiguous, so the quantiles sort rows
        # (over columns, strided, they cost ~0.4 ms a run); filled and sorted in place:
        # no second copy of it at any time
        self.kept = np.empty((samples, min(runs, max(1, ENVELOPE_BYTES // (4 * samples)))), dtype=np.float32)
        self.kept_runs = 0

    def add(self, errors_n: np.ndarray) -> None:
        from navtrade.analysis import _metrics_kernel  # numba loads on first use, not at import

        self.kept_runs += _metrics_kernel.envelope_add(np.ascontiguousarray(errors_n, dtype=float), self.sum_m,
                                                       self.abs_sum_n, self.kept, self.kept_runs)
        self.count += len(errors_n)

    def quantiles(self) -> np.ndarray:
        """(quantiles, samples), m: rows sorted in place, then their quantiles, a block of rows
        per core (numpy's sort releases the GIL; each row's quantiles are its own).

        Sorting first changes no value (a quantile is a function of the order statistics):
        numpy sorts float32 rows with SIMD, while ``np.quantile``'s partition at six order
        statistics runs scalar, on a strided copy (10001 rows of 838 runs, one core: 59 ms to
        sort, 200 ms for the quantiles unsorted, 52 ms of sorted rows, 3-4 ms through
        :func:`sorted_quantiles`)."""
        rows = self.kept[:, : self.kept_runs]
        blocks = np.array_split(np.arange(len(rows)), min(os.cpu_count() or 1, len(rows)))

        def block_quantiles(block: np.ndarray) -> np.ndarray:
            part = rows[block[0] : block[-1] + 1]
            part.sort(axis=1)
            return sorted_quantiles(part, ENVELOPE_QUANTILES)

        return np.concatenate(list(_threads.pool().map(block_quantiles, blocks)), axis=1)


def sorted_quantiles(rows: np.ndarray, probabilities: tuple[float, ...]) -> np.ndarray:
    """``np.quantile(rows, probabilities, axis=1)`` of rows sorted ascending (NaN last, as
    numpy sorts), bit for bit, from the two order statistics each quantile interpolates:
    numpy's linear quantile at ``q`` is that of the pair ``(x[i], x[i + 1])`` at the fraction
    ``q (n - 1) - i`` (``i`` its floor), the fraction computed as numpy computes it, so the
    full row's partition is never run. A row with a NaN gives NaN, as in numpy."""
    n = rows.shape[1]
    if n < 2:
        return np.quantile(rows, probabilities, axis=1)
    virtual = (n - 1) * np.asarray(probabilities, dtype=float)  # numpy's "virtual index" of each quantile
    below = np.minimum(np.floor(virtual).astype(int), n - 2)
    # the fraction as an array: a Python float would make numpy interpolate in float32
    out = np.concatenate([np.quantile(rows[:, i : i + 2], np.array([v - i]), axis=1) for i, v in zip(below, virtual)])
    out[:, np.isnan(rows[:, -1])] = np.nan
    return out


def _geodetic(truth: trajectory.Truth, errors_n: np.ndarray | None = None) -> dict[str, tuple]:
    """Latitude, longitude (deg) and altitude (m) of the truth, or of the estimate
    ``truth + errors_n`` (runs, time, 3) with ``errors_n``, for a ``wgs84`` truth."""
    position = truth.position_geodetic[:: truth.step_ratio]
    dims: tuple[str, ...] = ("time",)
    what = "true"
    if errors_n is not None:
        position = truth.mechanization.correct_position(np.broadcast_to(position, errors_n.shape), -errors_n)
        dims, what = ("run", "time"), "estimated"
    return {
        f"{'truth' if errors_n is None else 'estimate'}_{name}": (dims, values, {"units": unit, "long_name": f"{what} {name}"})
        for name, values, unit in (
            ("latitude", np.degrees(position[..., 0]), "deg"),
            ("longitude", np.degrees(position[..., 1]), "deg"),
            ("altitude", position[..., 2], "m"),
        )
    }


def simulate(scenario: Scenario, progress: Progress | None = None, keep_runs: int | None = None,
             fix_records: list | None = None, bounds: bool = True) -> xr.Dataset:
    """Simulate and return labelled results (``fix_records``: see :func:`position_errors`).

    Returns
    -------
    xarray.Dataset (every variable with ``units`` and ``long_name``):

    - for the first ``keep_runs`` runs (all by default, 0 allowed): ``error_n`` (run,
      time, axis), m, NED, navigation minus true position, and ``estimate_n`` = ``truth_n
      + error_n``; with ``ins.mechanization = "wgs84"`` also ``estimate_latitude``,
      ``estimate_longitude`` (deg) and ``estimate_altitude`` (m, ellipsoidal);
    - ``truth_n`` (time, axis), m, NED (and ``truth_latitude`` ... for ``wgs84``);
    - over all runs: ``mean_abs_error_n`` (time, axis), ``horizontal_error_mean`` (time)
      and ``horizontal_error_quantile`` (quantile, time), the 5, 50 and 95 % points of the
      horizontal error (see :data:`ENVELOPE_BYTES` for the run limit);
    - with ``bounds``: ``error_mean_n`` and ``error_3sigma_n`` (time, axis), the 3-sigma
      position bounds ``error_mean_n +- error_3sigma_n`` (:func:`position_bounds`; their
      ``source`` attribute says where from, NaN with a ``reason`` where there is none);
    - the metrics as scalar variables; the scenario in the attributes.
    """
    import xarray as xr  # only simulate labels its results: evaluate and the searches never load it

    truth = truth_of(scenario)
    time_s = truth.output_time_s
    kept, parts = [], []
    envelope = _Envelope(len(time_s), scenario.montecarlo.runs)
    keep = scenario.montecarlo.runs if keep_runs is None else keep_runs
    for runs in run_chunks(scenario.montecarlo.runs, chunk_size(scenario)):
        errors = position_errors(scenario, runs, fix_records=fix_records, cached=False)
        parts.append(RunStats.from_errors(errors))
        envelope.add(errors)
        if runs[0] < keep:
            kept.append(errors[: max(0, keep - runs[0])].copy())  # not a view of the whole chunk
        if progress:
            progress(len(runs))
    metrics = summarize(RunStats.concat(parts))
    error_n = np.concatenate(kept) if kept else np.empty((0, len(time_s), 3))
    truth_n = truth.position_n[:: truth.step_ratio]
    ned = {"units": "m", "frame": "NED"}
    variables = {
        "error_n": (("run", "time", "axis"), error_n, ned | {"long_name": "position error (navigation minus truth)"}),
        "truth_n": (("time", "axis"), truth_n, ned | {"long_name": "true position"}),
        "estimate_n": (("run", "time", "axis"), truth_n + error_n, ned | {"long_name": "estimated (navigation) position"}),
        "mean_abs_error_n": (("time", "axis"), envelope.abs_sum_n / scenario.montecarlo.runs,
                             ned | {"long_name": "mean absolute position error over all runs"}),
        "horizontal_error_mean": ("time", envelope.sum_m / envelope.count,
                                  {"units": "m", "long_name": "mean horizontal position error over all runs"}),
        "horizontal_error_quantile": (("quantile", "time"), envelope.quantiles(),
                                      {"units": "m", "long_name": "quantile over runs of the horizontal position error",
                                       "runs": envelope.kept_runs}),
    }
    if truth.position_geodetic is not None:
        variables |= _geodetic(truth) | _geodetic(truth, error_n)
    if bounds:
        found = position_bounds(scenario)
        info = {"source": found.source} | ({"reason": found.reason} if found.reason else {})
        variables["error_mean_n"] = (("time", "axis"), found.mean_n, ned | info | {"long_name": "expected position error (centre of the 3-sigma bounds)"})
        variables["error_3sigma_n"] = (("time", "axis"), 3.0 * found.sigma_n, ned | info | {"long_name": "3-sigma position error bound (3 standard deviations)"})
    variables |= {name: ((), value, {"units": "m"}) for name, value in metrics.items()}
    # one construction: each variable set afterwards was a merge and an alignment (~2 ms each)
    return xr.Dataset(
        variables,
        coords={
            "run": ("run", np.arange(len(error_n)), {"long_name": "Monte Carlo run index"}),
            "time": ("time", time_s, {"units": "s", "long_name": "time since start"}),
            "axis": ("axis", ["north", "east", "down"], {"long_name": "NED axis"}),
            "quantile": ("quantile", list(ENVELOPE_QUANTILES), {"units": "1", "long_name": "probability"}),
        },
        attrs={"model": scenario.fusion.model, "navtrade_version": __version__, "scenario_json": scenario.model_dump_json()},
    )
