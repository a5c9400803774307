"""The paper's fusion models on INS position errors.

All models work on errors in the NED frame: ``e_ins`` the free-INS position error,
a fix observes ``z = e_ins - e_fix`` (navigation position minus fix), the filter
estimates the error and the fused error is ``e_ins - estimate``.

``mems``        INS alone.
``mems+sm``     one position-velocity filter per horizontal axis on SM fixes
                (white-acceleration density ``mems_sm_accel_psd_m2ps3``); the vertical
                channel is unaided.
``vn+mems+sm``  the paper's cascade: filter 1 (position-velocity,
                ``vo_filter_accel_psd_m2ps3``) fuses the INS with VO every VO period
                (and the barometer in the vertical); filter 2 (position random walk,
                ``sm_filter_position_psd_m2ps``) estimates the remaining error of filter
                1's output from the SM fixes.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from navtrade.config import LINEAR_MODELS, Baro, Fusion, Scenario, SceneMatching, VisualOdometry
from navtrade.fusion.linear import AxisFilter, filtered, filtered_statistics, gain_sequence
from navtrade.sensors import scene_matching, visual_odometry

_VARIANCE_FLOOR_M2 = 1e-12  # keeps S > 0 for error-free fixes


@dataclass(frozen=True)
class Epochs:
    """Observation epochs every ``stride`` samples: ``indices`` (epochs,) shared by all
    runs, or (runs, epochs) per run (-1 past the flight) with ``first`` (runs,)."""

    stride: int
    indices: np.ndarray
    first: np.ndarray | None = None


def sm_epochs(
    sm: SceneMatching, step_s: float, samples: int, seed: int | None = None, runs: np.ndarray | None = None
) -> Epochs:
    """SM fix epochs; with ``sm.phase = "random"`` per run (``seed`` and ``runs`` required)."""
    stride = round(sm.interval_s / step_s)
    if sm.phase == "aligned":
        return Epochs(stride, scene_matching.fix_indices(sm, step_s, samples))
    if runs is None or seed is None:
        raise ValueError("sm.phase = 'random' needs the seed and the run indices")
    indices = scene_matching.run_fix_indices(sm, step_s, samples, seed, runs)
    return Epochs(stride, indices, scene_matching.first_fix_samples(sm, step_s, seed, runs))


def vo_epochs(vo: VisualOdometry, step_s: float, samples: int) -> Epochs:
    """VO (and barometer) epochs every ``vo.period_s``; none with ``vo.enabled = false``."""
    stride = round(vo.period_s / step_s)
    return Epochs(stride, np.arange(stride, samples, stride) if vo.enabled else np.arange(0))


def _priors(fusion: Fusion, order: int) -> tuple[float, ...]:
    return (fusion.initial_position_sigma_m**2, fusion.initial_velocity_sigma_mps**2)[:order]


def mems_sm_filter(sm: SceneMatching, fusion: Fusion) -> AxisFilter:
    r = scene_matching.sm_sigma_m(sm) ** 2 + _VARIANCE_FLOOR_M2
    return AxisFilter(2, fusion.mems_sm_accel_psd_m2ps3, r, _priors(fusion, 2))


def vo_filter(fusion: Fusion, noise_m: float) -> AxisFilter:
    """Filter 1 of the cascade on one axis observed with a step error ``noise_m`` (the VO
    step of :func:`navtrade.sensors.visual_odometry.filter_model`, or the baro noise)."""
    r = noise_m**2 + _VARIANCE_FLOOR_M2
    return AxisFilter(2, fusion.vo_filter_accel_psd_m2ps3, r, _priors(fusion, 2))


def sm_stage_filter(sm: SceneMatching, fusion: Fusion) -> AxisFilter:
    r = scene_matching.sm_sigma_m(sm) ** 2 + _VARIANCE_FLOOR_M2
    return AxisFilter(1, fusion.sm_filter_position_psd_m2ps, r, _priors(fusion, 1))


SmObserver = Callable[[int, np.ndarray, float, float], np.ndarray]
"""SM in the loop: ``observe(j, predicted_error_n, prior_var_m2, innovation_var_m2)`` gets the
predicted navigation error at SM epoch j (runs, 3) (m, NED; horizontal from the filter),
the filter's prior position variance and innovation variance per axis (m^2), and returns
the fix errors (runs, 2), NaN where no fix is used (``scenematch.inloop.linear_observer``)."""


def apply_filter(
    spec: AxisFilter,
    step_s: float,
    epochs: Epochs,
    errors: np.ndarray,
    fix_errors: np.ndarray | None,
    gate_sigma: float | None = None,
    observe: SmObserver | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """``errors - estimate`` for errors (runs, samples, total axes) and fix errors (runs,
    epochs, axes), m, or fixes on the horizontal axes from ``observe`` (errors (runs, samples,
    3): its vertical errors at the epochs go to the observer); the axes beyond the fixes' are
    copied. Written to ``out`` (runs, samples, total axes) when given (a view may be)."""
    out = np.empty_like(errors) if out is None else out
    count = epochs.indices.shape[-1]
    if count == 0:
        out[...] = errors
        return out
    seq = gain_sequence(spec, step_s, epochs.stride, count)
    if observe is None:
        return filtered(seq, errors, fix_errors, gate_sigma, epochs.first, out=out)
    vertical_m = errors[:, epochs.indices, 2]

    def step(j: int, predicted: np.ndarray) -> np.ndarray:
        predicted_n = np.concatenate([predicted, vertical_m[:, j, None]], axis=1)
        return observe(j, predicted_n, seq.P_prior[j, 0, 0], seq.innovation_var[j])

    return filtered(seq, errors, np.empty((len(errors), count, 2)), observe=step, out=out)


def filter_statistics(
    spec: AxisFilter, step_s: float, epochs: Epochs, errors: np.ndarray, fix_errors: np.ndarray,
    gate_sigma: float | None = None,
) -> np.ndarray:
    """The per-run statistics (runs, 6) of :func:`apply_filter`'s errors for fixes on the two
    horizontal axes (:func:`navtrade.fusion.linear.filtered_statistics`: not formed)."""
    count = epochs.indices.shape[-1]
    if count == 0:
        from navtrade.analysis import _metrics_kernel  # numba loads on first use, not at import

        return _metrics_kernel.run_stats(errors)
    seq = gain_sequence(spec, step_s, epochs.stride, count)
    return filtered_statistics(seq, errors, fix_errors, gate_sigma, epochs.first)


@dataclass(frozen=True)
class VoStage:
    """Everything filter 1 of the cascade reads (INS + VO horizontally, baro vertically).

    Attributes
    ----------
    step_s : output step, s.
    vo, baro : the VO and barometer models (their error draws).
    horizontal, vertical : the filters on x/y (VO) and on the down axis (baro).
    """

    step_s: float
    vo: VisualOdometry
    baro: Baro
    horizontal: AxisFilter
    vertical: AxisFilter

    @classmethod
    def of(
        cls, step_s: float, vo: VisualOdometry, baro: Baro, fusion: Fusion, track_n: np.ndarray | None = None
    ) -> "VoStage":
        """``track_n`` (samples, >= 2), m, NED: the true positions at the output samples, read
        by ``vo.model = "distance"``."""
        d = None if track_n is None else _displacements(vo_epochs(vo, step_s, len(track_n)), track_n)
        step_m = visual_odometry.filter_model(vo, d).step_m
        return cls(step_s, vo, baro, vo_filter(fusion, step_m), vo_filter(fusion, baro.noise_m))

    def epochs(self, samples: int) -> Epochs:
        return vo_epochs(self.vo, self.step_s, samples)


def _displacements(vo: Epochs, track_n: np.ndarray) -> np.ndarray:
    """True displacement of each VO period, (periods, 2), m, NED x/y."""
    return visual_odometry.displacements_n(track_n[np.concatenate([[0], vo.indices])])


def vo_stage(
    stage: VoStage, ins_errors_n: np.ndarray, seed: int, runs: np.ndarray, track_n: np.ndarray | None = None
) -> np.ndarray:
    """Errors after filter 1 of the cascade (INS + VO, baro vertical), (runs, samples, 3), m, NED
    (``track_n``: see :meth:`VoStage.of`)."""
    samples = ins_errors_n.shape[1]
    vo = stage.epochs(samples)
    d = None if track_n is None else _displacements(vo, track_n)
    vo_err = visual_odometry.vo_errors(stage.vo, len(vo.indices), seed, runs, d)[:, 1:]
    baro_err = visual_odometry.baro_errors(stage.baro, len(vo.indices), seed, runs)[:, 1:, None]
    stage1 = np.empty_like(ins_errors_n)
    apply_filter(stage.horizontal, stage.step_s, vo, ins_errors_n[..., :2], vo_err, out=stage1[..., :2])
    apply_filter(stage.vertical, stage.step_s, vo, ins_errors_n[..., 2:], baro_err, out=stage1[..., 2:])
    return stage1


def fuse(
    scenario: Scenario,
    ins_errors_n: np.ndarray,
    runs: np.ndarray,
    vo_stage_n: np.ndarray | None = None,
    sm_observe: SmObserver | None = None,
    track_n: np.ndarray | None = None,
    shared_draws: bool = True,
) -> np.ndarray:
    """Fused position errors of ``scenario.fusion.model`` (not ``eskf``).

    Parameters
    ----------
    ins_errors_n : ndarray, shape (runs, samples, 3), m, NED free-INS position errors.
    runs : run indices (they key the random draws).
    vo_stage_n : ndarray, shape (runs, samples, 3), m, NED, optional: :func:`vo_stage`
        of these INS errors already computed (``vn+mems+sm``; the Monte Carlo caches it).
    sm_observe : SM fixes in the loop (:data:`SmObserver`) instead of the statistical model;
        the epochs are then filtered one after the other (the gains stay shared).
    track_n : ndarray, shape (samples, >= 2), m, NED, true positions at the output
        samples (the ``distance`` VO model reads them).
    shared_draws : keep the SM stream's draws of every sample for the next call (sweeps);
        False for runs evaluated once (:func:`navtrade.sensors.scene_matching.sm_errors`).

    Returns
    -------
    ndarray, shape (runs, samples, 3), m, NED.
    """
    if scenario.fusion.model == "mems":
        return ins_errors_n.copy()
    spec, sm, prior = _sm_stage(scenario, ins_errors_n, runs, vo_stage_n, track_n)
    step = scenario.trajectory.step_s
    if sm_observe is None:
        fixes = scene_matching.sm_errors(scenario.sm, sm.indices, prior.shape[1], scenario.montecarlo.seed, runs,
                                         shared_draws)
        return apply_filter(spec, step, sm, prior, fixes, scenario.fusion.sm_gate_sigma)
    return apply_filter(spec, step, sm, prior, None, observe=sm_observe)


def fused_statistics(
    scenario: Scenario,
    ins_errors_n: np.ndarray,
    runs: np.ndarray,
    vo_stage_n: np.ndarray | None = None,
    track_n: np.ndarray | None = None,
    shared_draws: bool = True,
) -> np.ndarray:
    """The per-run statistics of :func:`fuse`'s errors, the columns of
    :class:`navtrade.analysis.metrics.RunStats` (runs, 6), without forming the errors: the
    SM filter and the statistics of a run are one compiled pass (:func:`filter_statistics`).
    Parameters as :func:`fuse` (``mems+sm`` or ``vn+mems+sm``, the SM fixes drawn, not in
    the loop)."""
    spec, sm, prior = _sm_stage(scenario, ins_errors_n, runs, vo_stage_n, track_n)
    fixes = scene_matching.sm_errors(scenario.sm, sm.indices, prior.shape[1], scenario.montecarlo.seed, runs,
                                     shared_draws)
    return filter_statistics(spec, scenario.trajectory.step_s, sm, prior, fixes, scenario.fusion.sm_gate_sigma)


def _sm_stage(
    scenario: Scenario, ins_errors_n: np.ndarray, runs: np.ndarray, vo_stage_n: np.ndarray | None,
    track_n: np.ndarray | None,
) -> tuple[AxisFilter, Epochs, np.ndarray]:
    """The SM filter of a ``mems+sm`` or ``vn+mems+sm`` scenario, its epochs and the errors
    it filters (the free INS', or filter 1's output), (runs, samples, 3), m, NED (the SM
    filter is horizontal: the vertical passes through)."""
    model = scenario.fusion.model
    step = scenario.trajectory.step_s
    seed = scenario.montecarlo.seed
    sm = sm_epochs(scenario.sm, step, ins_errors_n.shape[1], seed, runs)
    if model == "mems+sm":
        return mems_sm_filter(scenario.sm, scenario.fusion), sm, ins_errors_n
    if model == "vn+mems+sm":
        if vo_stage_n is None:
            stage = VoStage.of(step, scenario.vo, scenario.baro, scenario.fusion, track_n)
            vo_stage_n = vo_stage(stage, ins_errors_n, seed, runs, track_n)
        return sm_stage_filter(scenario.sm, scenario.fusion), sm, vo_stage_n
    raise ValueError(f"fusion.model = {model!r}: the linear models are {', '.join(LINEAR_MODELS)}")
