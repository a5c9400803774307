"""Closed-loop error-state Kalman filter (ESKF): INS + VO + barometer + SM at once.

The equations are stated in full in ``docs/eskf.md`` ("ESKF"); the code follows
them line by line.

Error state (19, or 25 with an in-run bias), every component "estimate minus truth":

====  =======  =================================================================
idx   name     meaning
====  =======  =================================================================
0:3   dp_n     position error, m, NED
3:6   dv       velocity error, m/s, in the mechanization's velocity frame: body
               (``kinematic``: the paper's ``v_b += a dt``, ``p += C_nb v_b dt``) or NED
6:9   phi_n    attitude error, rad, NED: ``C_nb_est = (I - [phi x]) C_nb_true``
9:12  dbg_b    gyro bias estimate minus true gyro bias, rad/s, body
12:15 dba_b    accelerometer bias estimate minus true bias, m/s^2, body
15:17 de_vo    VO horizontal error estimate minus true VO error, m, NED x/y
17:19 dd_vo    VO drift estimate minus true drift, m/s, NED x/y
19:22 dgm_g    Gauss-Markov in-run gyro bias error, rad/s, body (only with one)
22:25 dgm_a    Gauss-Markov in-run accelerometer bias error, m/s^2, body (same)
====  =======  =================================================================

Design (see the docs for the assumptions):

* **Gains are data independent.** F is linearized about the truth trajectory,
  the measurement times and R are fixed, so one covariance pass per scenario gives
  the gain of every update for every run (:func:`schedule`, cached).
* **Closed loop.** Each run keeps its own navigation state (attitude, velocity,
  position), bias compensation and VO-error estimate; after every update the
  estimated errors are removed from them and the error state is reset to zero,
  so the prior error-state mean is always zero and an update is ``dx = K y``
  with ``y`` the predicted minus the measured observation.
* **Batching.** Runs are vectorized; time is a Python loop over the segments
  between updates (the INS inside a segment is the truth's mechanization,
  :mod:`navtrade.mechanization`, exactly like the free INS, so an ideal IMU
  reproduces the truth). The per-run state is a :class:`NominalState`; a run is
  "propagate, update, inject" (:func:`run`).

Known means of the paper's ``rand`` terms are compensated: the IMU uniform term
``w U`` has mean ``w/2`` (the bias estimates start there) and the VO error grows
by ``error_m/2`` per period on average (the drift estimate starts at
``error_m / (2 period_s)``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from navtrade import kinematics
from navtrade._cache import cached
from navtrade.config import MonteCarlo, Scenario
from navtrade.fusion import kalman, models
from navtrade.mechanization import INS_STATES, Mechanization
from navtrade.sensors import imu as imu_model
from navtrade.sensors import scene_matching, visual_odometry
from navtrade.trajectory import Truth, truth_at
from navtrade.units import DPH, UG

N_STATES = 19
POS, VEL, ATT, BG, BA, EVO, DVO = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12),
                                   slice(12, 15), slice(15, 17), slice(17, 19))
GM_G, GM_A = slice(19, 22), slice(22, 25)
"""Gauss-Markov in-run bias errors (gyro rad/s, accelerometer m/s^2, body), appended when
the IMU has such a bias (``NoiseModel.n_states == 25``); they couple like dbg and dba."""

INITIAL_ATTITUDE_SIGMA_RAD = 1e-3
"""Prior attitude sigma, rad. The INS starts at the true attitude (``ins.py``); a
small positive prior (an alignment residual of 0.06 deg) keeps P0 positive definite."""
MEASUREMENT_VARIANCE_FLOOR_M2 = 1e-6
"""Added to every R (1 mm): VO has no white error and ideal fixes have none at all."""
_GYRO_BIAS_SIGMA_FLOOR_RPS = 1e-9
_ACCEL_BIAS_SIGMA_FLOOR_MPS2 = 1e-7
_VO_ERROR_SIGMA_M = 1e-3  # VO starts at the truth (vo_errors epoch 0 is 0)
_VO_DRIFT_SIGMA_FLOOR_MPS = 1e-6
_CHUNK_STEPS = 2048  # IMU steps discretized at once (bounds memory)


# ----------------------------------------------------------------------------- model


@dataclass(frozen=True)
class NoiseModel:
    """Filter noise in SI units, derived from the scenario (docs: "Q" and "R").

    Attributes
    ----------
    gyro_psd : (rad/s)^2 s, white rate noise density: ARW^2 + w_g^2 h / 12.
    accel_psd : (m/s^2)^2 s, white acceleration noise density: VRW^2 + w_a^2 h / 12.
    vo_psd_m2ps : m^2/s, VO error random walk (paper: error_m^2 / (12 period_s)).
    vo_drift_psd_m2ps3 : m^2/s^3, VO drift random walk (0 for the paper's VO;
        ``visual_odometry.filter_model``).
    gyro_uniform_mean_rps, accel_uniform_mean_mps2 : mean of the uniform white term, w/2.
    vo_drift_mean_mps : mean VO drift (paper: error_m / (2 period_s)).
    p0 : (n_states,) prior variances.
    r_vo_m2, r_baro_m2, r_sm_m2 : observation variances per axis, m^2.
    gauss_markov : None, or the (gyro, accelerometer) in-run bias processes as
        ((sigma rad/s, T s), (sigma m/s^2, T s)): ``b' = -b / T + w``, ``E[w w'] = 2 sigma^2 / T``.
    """

    gyro_psd: float
    accel_psd: float
    vo_psd_m2ps: float
    vo_drift_psd_m2ps3: float
    gyro_uniform_mean_rps: float
    accel_uniform_mean_mps2: float
    vo_drift_mean_mps: float
    p0: np.ndarray
    r_vo_m2: float
    r_baro_m2: float
    r_sm_m2: float
    gauss_markov: tuple[tuple[float, float], tuple[float, float]] | None = None

    @property
    def n_states(self) -> int:
        return N_STATES if self.gauss_markov is None else GM_A.stop


def _gauss_markov(terms) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """The in-run bias processes of the IMU terms, sigma floored (a sensor without one gets
    a negligible process, so that P stays positive definite)."""
    if not (terms.gyro_bias_instability_dph or terms.accel_bias_instability_ug):
        return None
    # the correlation time of a sensor without a process does not matter: a day
    return ((max(terms.gyro_bias_instability_dph * DPH, _GYRO_BIAS_SIGMA_FLOOR_RPS), terms.gyro_bias_correlation_s or 86400.0),
            (max(terms.accel_bias_instability_ug * UG, _ACCEL_BIAS_SIGMA_FLOOR_MPS2), terms.accel_bias_correlation_s or 86400.0))


def noise_model(scenario: Scenario, imu_step_s: float, vo_displacement_n: np.ndarray | None = None) -> NoiseModel:
    """The filter's Q, R and prior from the scenario's sensor models
    (``vo_displacement_n``: the true displacement per VO period, for ``vo.model = "distance"``)."""
    terms = imu_model.resolve_terms(scenario.imu)
    stats = imu_model.increment_statistics(scenario.imu, imu_step_s)
    vo = visual_odometry.filter_model(scenario.vo, vo_displacement_n)
    f = scenario.fusion
    sigma = np.concatenate([
        np.full(3, f.initial_position_sigma_m),
        np.full(3, f.initial_velocity_sigma_mps),
        np.full(3, INITIAL_ATTITUDE_SIGMA_RAD),
        np.full(3, max(terms.gyro_bias_dph * DPH, _GYRO_BIAS_SIGMA_FLOOR_RPS)),
        np.full(3, max(terms.accel_bias_ug * UG, _ACCEL_BIAS_SIGMA_FLOOR_MPS2)),
        np.full(2, _VO_ERROR_SIGMA_M),
        # paper: the drift mean is known (eps/2 per period), its prior allows 100 % error
        np.full(2, max(vo.drift_sigma_mps, _VO_DRIFT_SIGMA_FLOOR_MPS)),
    ])
    gauss_markov = _gauss_markov(terms)
    if gauss_markov is not None:  # stationary from the start: prior sigma^2
        sigma = np.concatenate([sigma, np.full(3, gauss_markov[0][0]), np.full(3, gauss_markov[1][0])])
    floor = MEASUREMENT_VARIANCE_FLOOR_M2
    return NoiseModel(
        gyro_psd=stats.gyro_psd,
        accel_psd=stats.accel_psd,
        vo_psd_m2ps=vo.white_psd_m2ps,
        vo_drift_psd_m2ps3=vo.drift_psd_m2ps3,
        gyro_uniform_mean_rps=stats.gyro_uniform_mean_rps,
        accel_uniform_mean_mps2=stats.accel_uniform_mean_mps2,
        vo_drift_mean_mps=vo.drift_mean_mps,
        p0=sigma**2,
        r_vo_m2=floor,
        r_baro_m2=scenario.baro.noise_m**2 + floor,
        r_sm_m2=scene_matching.sm_sigma_m(scenario.sm) ** 2 + floor,
        gauss_markov=gauss_markov,
    )


def continuous_noise(model: NoiseModel) -> np.ndarray:
    """Qc (n_states, n_states). The rate and acceleration noises enter through C_nb, but
    they are isotropic, so ``C q I C' = q I`` and Qc is constant; a Gauss-Markov bias
    adds ``2 sigma^2 / T`` on its states."""
    n = model.n_states
    Qc = np.zeros((n, n))
    Qc[VEL, VEL] = model.accel_psd * np.eye(3)
    Qc[ATT, ATT] = model.gyro_psd * np.eye(3)
    Qc[EVO, EVO] = model.vo_psd_m2ps * np.eye(2)
    Qc[DVO, DVO] = model.vo_drift_psd_m2ps3 * np.eye(2)
    if model.gauss_markov is not None:
        for states, (sigma, time_s) in zip((GM_G, GM_A), model.gauss_markov):
            Qc[states, states] = 2.0 * sigma**2 / time_s * np.eye(3)
    return Qc


def system_matrices(truth: Truth, start: int = 0, stop: int | None = None, gauss_markov=None) -> np.ndarray:
    """F of IMU steps ``start..stop-1``, linearized about the truth at mid-step, (steps, n, n).

    The INS block (position, velocity, attitude, biases) is the truth's mechanization's
    (:meth:`navtrade.mechanization.Mechanization.error_dynamics`); then
    ``de_vo' = dd_vo``; turn-on biases and drift are constant. With ``gauss_markov``
    (:attr:`NoiseModel.gauss_markov`) the in-run bias states enter where dbg and dba do
    and decay, ``F_bb = -I / T`` (n = 25; else n = 19).
    """
    stop = len(truth.delta_theta_b) if stop is None else stop
    n = N_STATES if gauss_markov is None else GM_A.stop
    F = np.zeros((stop - start, n, n))
    F[:, :INS_STATES, :INS_STATES] = truth.mechanization.error_dynamics(truth, start, stop)
    F[:, EVO, DVO] = np.eye(2)
    if gauss_markov is not None:
        for states, like, (_, time_s) in zip((GM_G, GM_A), (BG, BA), gauss_markov):
            F[:, :, states] = F[:, :, like]
            F[:, states, states] = -np.eye(3) / time_s
    return F


_MAX_SERIES_TERMS = 16
_SERIES_RTOL = 1e-17
"""The series of a non-nilpotent F stops once a term is below this fraction of the first
order one: every term beyond the third carries a factor |F_slow h| <~ 1e-3 (Earth rates,
2 g / R, 1 / T of a bias process at h = 0.1 s), so that takes about 8 terms."""


def discretize(F: np.ndarray, Qc: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Batched :func:`navtrade.fusion.kalman.van_loan` for these F, (steps, n, n) each.

    ``Phi(s) = sum_j (F s)^j / j!`` and the Van Loan integral ``Qd = int_0^dt Phi(s) Qc
    Phi(s)' ds`` by Gauss-Legendre. The flat-earth F are nilpotent, ``F^4 = 0``
    (couplings bias -> attitude -> velocity -> position, chains of length <= 3): the
    series ends at F^3, the integrand is a polynomial of degree <= 6 and 4 nodes
    integrate it exactly. Otherwise (Earth terms, Gauss-Markov biases) the series runs
    until its terms fall below ``_SERIES_RTOL`` and the quadrature takes enough nodes for
    every product of terms that matters (:func:`_series_discretize`). Same result as
    ``kalman.van_loan`` (scipy ``expm``, 2-5 ms a call: a 10 000-step flight would take
    tens of seconds); tests compare the two.
    """
    F2 = F @ F
    F3 = F2 @ F
    if (F3 @ F).any():
        return _series_discretize(F, Qc, dt_s)
    eye = np.eye(F.shape[-1])

    def phi(s: float) -> np.ndarray:
        return eye + F * s + F2 * (s * s / 2.0) + F3 * (s**3 / 6.0)

    Qd = np.zeros_like(F)
    for node, weight in zip(*np.polynomial.legendre.leggauss(4)):
        P = phi(0.5 * dt_s * (node + 1.0))
        Qd += (0.5 * dt_s * weight) * (P @ Qc @ np.swapaxes(P, -1, -2))
    return phi(dt_s), 0.5 * (Qd + np.swapaxes(Qd, -1, -2))


def _series_discretize(F: np.ndarray, Qc: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`discretize` for a non-nilpotent F: every Phi(s) at once as ``sum_j A_j s^j``,
    ``A_j = F^j / j!`` (one matrix product over the stacked terms)."""
    terms = [np.broadcast_to(np.eye(F.shape[-1]), F.shape), F]
    first = np.abs(F).max() * dt_s
    while len(terms) < _MAX_SERIES_TERMS:
        terms.append(terms[-1] @ F / len(terms))
        if np.abs(terms[-1]).max() * dt_s ** (len(terms) - 1) <= _SERIES_RTOL * first:
            break
    A = np.stack(terms)  # (terms, steps, n, n)
    # n nodes integrate s^d exactly for d <= 2 n - 1: every product A_i Qc A_j' with
    # i + j <= J + 5 (J the last term); the others have max(i, j) > (J + 5) / 2, a factor
    # below ~1e-16 of the leading terms
    nodes, weights = np.polynomial.legendre.leggauss(max(4, (len(terms) + 5) // 2))
    s = np.concatenate([0.5 * dt_s * (nodes + 1.0), [dt_s]])
    P = np.tensordot(s[:, None] ** np.arange(len(terms)), A, axes=(1, 0))  # (nodes + 1, steps, n, n)
    nodal = P[:-1] @ Qc @ np.swapaxes(P[:-1], -1, -2)
    Qd = np.tensordot(0.5 * dt_s * weights, nodal, axes=(0, 0))
    return P[-1], 0.5 * (Qd + np.swapaxes(Qd, -1, -2))


def observation_matrices(n_states: int = N_STATES) -> tuple[np.ndarray, np.ndarray]:
    """H of the VO + baro update (3, n) and of the SM update (2, n).

    VO:   y = p_est[x, y] + e_vo_est - z_vo   = dp[x, y] + de_vo + noise
    baro: y = p_est[z] - z_baro                = dp[z] + noise
    SM:   y = p_est[x, y] - z_sm               = dp[x, y] + noise
    """
    H_vo = np.zeros((3, n_states))
    H_vo[0, 0] = H_vo[1, 1] = H_vo[2, 2] = 1.0
    H_vo[0, 15] = H_vo[1, 16] = 1.0
    H_sm = np.zeros((2, n_states))
    H_sm[0, 0] = H_sm[1, 1] = 1.0
    return H_vo, H_sm


# ------------------------------------------------------------------- covariance pass


@dataclass(frozen=True)
class Schedule:
    """The data-independent part of the filter: every gain of the flight.

    Attributes
    ----------
    events : (events,) IMU sample indices with an update, increasing.
    vo_epoch : (events,) VO epoch number updated there, -1 if none.
    sm_fix : (events,) SM fix number updated there, -1 if none.
    K_vo : (vo epochs, n, 3) gains (n = noise.n_states) of the VO + baro updates.
    K_sm : (fixes, n, 2) gains of the SM updates (applied after the VO update of
        the same epoch).
    S_sm : (fixes, 2, 2) SM innovation covariances, m^2.
    sigma : (samples, n) posterior standard deviations at the output samples.
    P_position : (samples, 3, 3) posterior position covariance, m^2.
    P : (samples, n, n) full posterior covariance, only with ``diagnostics``.
    min_eigenvalue, min_correlation_eigenvalue : (imu samples,) smallest eigenvalue
        of P and of its correlation matrix after every IMU step (prior, or
        posterior at updates), only with ``diagnostics``.
    noise : the noise model used.
    """

    events: np.ndarray
    vo_epoch: np.ndarray
    sm_fix: np.ndarray
    K_vo: np.ndarray
    K_sm: np.ndarray
    S_sm: np.ndarray
    sigma: np.ndarray
    P_position: np.ndarray
    noise: NoiseModel
    P: np.ndarray | None = None
    min_eigenvalue: np.ndarray | None = None
    min_correlation_eigenvalue: np.ndarray | None = None


def _epochs(scenario: Scenario, truth: Truth) -> tuple[np.ndarray, np.ndarray]:
    """VO and SM epochs as IMU sample indices (same grids as ``fusion.models``)."""
    samples = len(truth.output_time_s)
    vo = models.vo_epochs(scenario.vo, scenario.trajectory.step_s, samples).indices
    sm = models.sm_epochs(scenario.sm, scenario.trajectory.step_s, samples).indices
    return vo * truth.step_ratio, sm * truth.step_ratio


def _vo_displacements(scenario: Scenario, truth: Truth) -> np.ndarray:
    """True horizontal displacement of each VO period, (vo epochs, 2), m."""
    vo_at, _ = _epochs(scenario, truth)
    return visual_odometry.displacements_n(truth.position_n[np.concatenate([[0], vo_at])])


class _Pass:
    """One scenario's covariance recursion: its update grid, its P and its outputs,
    advanced over the flight a chunk of shared Phi and Qd at a time."""

    def __init__(self, scenario: Scenario, truth: Truth, model: NoiseModel, diagnostics: bool):
        steps = len(truth.delta_theta_b)
        self.ratio = truth.step_ratio
        self.model = model
        self.diagnostics = diagnostics
        n = model.n_states
        self.H_vo, self.H_sm = observation_matrices(n)
        self.R_vo = np.diag([model.r_vo_m2, model.r_vo_m2, model.r_baro_m2])
        self.R_sm = model.r_sm_m2 * np.eye(2)
        vo_at, sm_at = _epochs(scenario, truth)
        self.events = np.union1d(vo_at, sm_at).astype(int)
        vo_epoch = np.searchsorted(vo_at, self.events)
        self.vo_epoch = np.where(np.isin(self.events, vo_at), vo_epoch, -1)
        sm_fix = np.searchsorted(sm_at, self.events)
        self.sm_fix = np.where(np.isin(self.events, sm_at), sm_fix, -1)
        self.is_vo = np.full(steps + 1, -1)
        self.is_vo[vo_at] = np.arange(len(vo_at))
        self.is_sm = np.full(steps + 1, -1)
        self.is_sm[sm_at] = np.arange(len(sm_at))

        samples = steps // self.ratio + 1
        self.K_vo = np.empty((len(vo_at), n, 3))
        self.K_sm = np.empty((len(sm_at), n, 2))
        self.S_sm = np.empty((len(sm_at), 2, 2))
        self.sigma = np.empty((samples, n))
        self.P_position = np.empty((samples, 3, 3))
        self.P_all = np.empty((samples, n, n)) if diagnostics else None
        self.min_eig = np.empty(steps + 1) if diagnostics else None
        self.min_corr = np.empty(steps + 1) if diagnostics else None
        self.P = np.diag(model.p0)
        self._record(0)

    def _record(self, i: int) -> None:
        P = self.P
        if self.diagnostics:
            eig = np.linalg.eigvalsh(P)
            d = 1.0 / np.sqrt(np.diag(P))
            self.min_eig[i] = eig[0]
            self.min_corr[i] = np.linalg.eigvalsh(P * d[:, None] * d[None, :])[0]
        if i % self.ratio == 0:
            j = i // self.ratio
            np.sqrt(P.diagonal(), out=self.sigma[j])  # a view: np.diag's copy and checks were a tenth of the pass
            self.P_position[j] = P[POS, POS]
            if self.diagnostics:
                self.P_all[j] = P

    def advance(self, Phi: np.ndarray, Qd: np.ndarray, start: int) -> None:
        """Predict through IMU steps ``start..start + len(Phi) - 1``, updating at their epochs."""
        P = self.P
        for k in range(start, start + len(Phi)):
            P = kalman.predict(P, Phi[k - start], Qd[k - start])
            i = k + 1
            if self.is_vo[i] >= 0:
                self.K_vo[self.is_vo[i]], P, _ = kalman.correct(P, self.H_vo, self.R_vo)
            if self.is_sm[i] >= 0:
                self.K_sm[self.is_sm[i]], P, self.S_sm[self.is_sm[i]] = kalman.correct(P, self.H_sm, self.R_sm)
            self.P = P
            self._record(i)

    def result(self) -> Schedule:
        return Schedule(
            events=self.events, vo_epoch=self.vo_epoch, sm_fix=self.sm_fix, K_vo=self.K_vo, K_sm=self.K_sm,
            S_sm=self.S_sm, sigma=self.sigma, P_position=self.P_position, noise=self.model,
            P=self.P_all, min_eigenvalue=self.min_eig, min_correlation_eigenvalue=self.min_corr,
        )


def _passes(scenarios: Sequence[Scenario], models: Sequence[NoiseModel], truth: Truth,
            diagnostics: bool = False) -> list[Schedule]:
    """The covariance passes of scenarios that share the truth, the Gauss-Markov terms and
    Qc (so Phi and Qd): each chunk's Phi and Qd are computed once and advance every P."""
    h = truth.imu_step_s
    steps = len(truth.delta_theta_b)
    gauss_markov = models[0].gauss_markov
    Qc = continuous_noise(models[0])
    passes = [_Pass(s, truth, m, diagnostics) for s, m in zip(scenarios, models)]
    for start in range(0, steps, _CHUNK_STEPS):
        stop = min(start + _CHUNK_STEPS, steps)
        Phi, Qd = discretize(system_matrices(truth, start, stop, gauss_markov), Qc, h)
        for one in passes:
            one.advance(Phi, Qd, start)
    return [one.result() for one in passes]


def covariance_pass(scenario: Scenario, truth: Truth, diagnostics: bool = False) -> Schedule:
    """Run the covariance recursion once over the flight (uncached; see :func:`schedule`).

    Per IMU step ``P = Phi P Phi' + Qd``; at a VO epoch the VO + baro update, at
    an SM epoch then the SM update, each ``kalman.correct`` (Joseph form).
    """
    model = noise_model(scenario, truth.imu_step_s, _vo_displacements(scenario, truth))
    return _passes([scenario], [model], truth, diagnostics)[0]


def _cache_key(scenario: Scenario) -> Scenario:
    """The scenario :func:`schedule` caches under: its ``montecarlo`` table and name at their defaults."""
    default_name = Scenario.model_fields["name"].default
    return scenario.model_copy(update={"montecarlo": MonteCarlo(), "name": default_name})


def schedule(scenario: Scenario) -> Schedule:
    """The cached :func:`covariance_pass` of a scenario (shared by all runs and seeds).

    The key is the scenario with its ``montecarlo`` table and name at their defaults:
    every other key, present or added later, keys it (``tests/unit/test_cache.py`` checks
    both that and that the pass reads no ``montecarlo`` key).
    """
    return _schedule(_cache_key(scenario))


def schedules(scenarios: Sequence[Scenario]) -> list[Schedule]:
    """:func:`schedule` of many scenarios, those not cached yet computed together: scenarios
    with the same truth, Gauss-Markov terms and Qc (e.g. differing only in their SM or VO
    update settings) share each chunk's Phi and Qd, the pass's dearest part. Fills the
    cache that :func:`schedule` reads; each Schedule equals the single pass's bit for bit."""
    keys = [_cache_key(s) for s in scenarios]
    found: dict[Scenario, Schedule] = {}
    groups: dict[tuple, tuple[Truth, list[Scenario], list[NoiseModel]]] = {}
    for key in dict.fromkeys(keys):
        if _schedule.key(key) in _schedule.cache:
            found[key] = _schedule(key)
            continue
        # the inputs covariance_pass's Phi and Qd read: the truth (and its IMU step), the
        # Gauss-Markov terms and Qc
        truth = truth_at(key.trajectory, key.imu.rate_hz, key.ins.mechanization)
        model = noise_model(key, truth.imu_step_s, _vo_displacements(key, truth))
        group = (key.trajectory, key.imu.rate_hz, key.ins.mechanization, model.gauss_markov,
                 continuous_noise(model).tobytes())
        _, members, models = groups.setdefault(group, (truth, [], []))
        members.append(key)
        models.append(model)
    for truth, members, models in groups.values():
        for key, sched in zip(members, _passes(members, models, truth)):
            found[key] = _schedule.cache.put(_schedule.key(key), sched)
    return [found[key] for key in keys]


@cached(max_bytes=256 * 2**20)
def _schedule(scenario: Scenario) -> Schedule:
    truth = truth_at(scenario.trajectory, scenario.imu.rate_hz, scenario.ins.mechanization)
    return covariance_pass(scenario, truth)


# ---------------------------------------------------------------- per-run feedback loop


@dataclass(frozen=True)
class EskfResult:
    """Per-run outputs of the filter.

    Attributes
    ----------
    position_error_n : (runs, samples, 3), m, NED, navigation position minus truth.
    gyro_bias_rps : (runs, samples, 3), rad/s, body, gyro bias estimate (the
        compensation applied), or None when not recorded.
    accel_bias_mps2 : (runs, samples, 3), m/s^2, body, accelerometer bias estimate.
    vo_drift_mps : (runs, 2), m/s, NED x/y, final VO drift estimate.
    sm_accepted : (runs, fixes) bool, SM fixes that passed the gate.
    """

    position_error_n: np.ndarray
    gyro_bias_rps: np.ndarray | None
    accel_bias_mps2: np.ndarray | None
    vo_drift_mps: np.ndarray
    sm_accepted: np.ndarray


def _dot_rows(y: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``K @ y[r]`` for every run r, (runs, n); row-wise, so batch-size independent."""
    return (y[:, None, :] * K[None, :, :]).sum(axis=-1)


@dataclass(frozen=True)
class NominalState:
    """The ESKF's nominal state of every run (leading axis: runs).

    Attributes
    ----------
    mechanization : the strapdown mechanization it navigates with.
    C_nb : (runs, 3, 3), body-to-NED.
    velocity : (runs, 3), m/s, in the mechanization's velocity frame.
    position : (runs, 3), the mechanization's position coordinates.
    gyro_bias_rps, accel_bias_mps2 : (runs, 3), body, the bias compensation.
    vo_error_m : (runs, 2), m, NED x/y, VO error estimate.
    vo_drift_mps : (runs, 2), m/s, NED x/y, VO drift estimate.
    gyro_gm_rps, accel_gm_mps2 : (runs, 3), body, Gauss-Markov in-run bias estimates
        (compensated too; they decay as ``exp(-t / T)`` between updates), zero without one.
    gauss_markov : :attr:`NoiseModel.gauss_markov`.
    """

    mechanization: Mechanization
    C_nb: np.ndarray
    velocity: np.ndarray
    position: np.ndarray
    gyro_bias_rps: np.ndarray
    accel_bias_mps2: np.ndarray
    vo_error_m: np.ndarray
    vo_drift_mps: np.ndarray
    gyro_gm_rps: np.ndarray
    accel_gm_mps2: np.ndarray
    gauss_markov: tuple[tuple[float, float], tuple[float, float]] | None

    @classmethod
    def at_truth(cls, truth: Truth, model: NoiseModel, n_runs: int) -> NominalState:
        """The true navigation state; biases and VO drift at their known means."""
        C_nb, velocity, position = truth.mechanization.initial_state(truth)
        runs = (n_runs,)
        return cls(
            truth.mechanization,
            np.broadcast_to(C_nb, runs + (3, 3)).copy(),
            np.broadcast_to(velocity, runs + (3,)).copy(),
            np.broadcast_to(position, runs + (3,)).copy(),
            np.full(runs + (3,), model.gyro_uniform_mean_rps),
            np.full(runs + (3,), model.accel_uniform_mean_mps2),
            np.zeros(runs + (2,)),
            np.full(runs + (2,), model.vo_drift_mean_mps),
            np.zeros(runs + (3,)),
            np.zeros(runs + (3,)),
            model.gauss_markov,
        )

    def propagate(self, delta_theta_b: np.ndarray, delta_v_b: np.ndarray, step_s: float):
        """Strapdown over measured increments (runs, steps, 3) with the bias compensation held.

        Returns the state at the last sample and the solution along the segment
        (:class:`navtrade.mechanization.Strapdown`, (runs, steps + 1, ...)).
        """
        steps = delta_theta_b.shape[1]
        gyro, accel = self.gyro_bias_rps[:, None, :], self.accel_bias_mps2[:, None, :]
        gm = {}
        if self.gauss_markov is not None:
            (_, time_g), (_, time_a) = self.gauss_markov
            mid_s = (np.arange(steps) + 0.5)[None, :, None] * step_s  # mid-step decay
            gyro = gyro + self.gyro_gm_rps[:, None, :] * np.exp(-mid_s / time_g)
            accel = accel + self.accel_gm_mps2[:, None, :] * np.exp(-mid_s / time_a)
            gm = {"gyro_gm_rps": self.gyro_gm_rps * np.exp(-steps * step_s / time_g),
                  "accel_gm_mps2": self.accel_gm_mps2 * np.exp(-steps * step_s / time_a)}
        segment = self.mechanization.propagate(
            self.C_nb, self.velocity, self.position, delta_theta_b - gyro * step_s, delta_v_b - accel * step_s, step_s,
        )
        return replace(
            self, C_nb=segment.C_nb[:, -1], velocity=segment.velocity[:, -1], position=segment.position[:, -1],
            vo_error_m=self.vo_error_m + self.vo_drift_mps * (steps * step_s),  # follows its drift estimate
            **gm,
        ), segment

    def inject(self, dx: np.ndarray) -> NominalState:
        """Remove estimated errors dx (runs, n_states) (then the error state is 0).

        ``x <- x - dx`` for position, velocity, biases and VO states; attitude
        ``C_nb <- exp([phi x]) C_nb`` since ``C_true = (I + [phi x]) C_est``. The reset
        Jacobian is taken as the identity (first order in phi).
        """
        return replace(
            self,
            C_nb=kinematics.rotation_matrices(dx[:, ATT]) @ self.C_nb,
            velocity=self.velocity - dx[:, VEL],
            position=self.mechanization.correct_position(self.position, dx[:, POS]),
            gyro_bias_rps=self.gyro_bias_rps - dx[:, BG],
            accel_bias_mps2=self.accel_bias_mps2 - dx[:, BA],
            vo_error_m=self.vo_error_m - dx[:, EVO],
            vo_drift_mps=self.vo_drift_mps - dx[:, DVO],
            gyro_gm_rps=self.gyro_gm_rps - dx[:, GM_G] if self.gauss_markov else self.gyro_gm_rps,
            accel_gm_mps2=self.accel_gm_mps2 - dx[:, GM_A] if self.gauss_markov else self.accel_gm_mps2,
        )

    def position_n(self, truth: Truth, sample: int) -> np.ndarray:
        """Position (runs, 3), m, NED, about the truth (minus ``truth.position_n[sample]``: the error)."""
        return self.mechanization.position_n(self.position, truth, sample)


@dataclass(frozen=True)
class _Errors:
    """The measurement errors of a batch of runs (the same draws as ``fusion.models``)."""

    vo_m: np.ndarray  # (runs, vo epochs, 2)
    baro_m: np.ndarray  # (runs, vo epochs)
    sm_m: np.ndarray  # (runs, fixes, 2)

    @classmethod
    def draw(cls, scenario: Scenario, truth: Truth, runs: np.ndarray) -> _Errors:
        vo_at, sm_at = _epochs(scenario, truth)
        seed, samples = scenario.montecarlo.seed, len(truth.output_time_s)
        return cls(
            visual_odometry.vo_errors(scenario.vo, len(vo_at), seed, runs, _vo_displacements(scenario, truth))[:, 1:],
            visual_odometry.baro_errors(scenario.baro, len(vo_at), seed, runs)[:, 1:],
            scene_matching.sm_errors(scenario.sm, sm_at // truth.step_ratio, samples, seed, runs),
        )


SmFixes = Callable[[int, int, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""SM in the loop: ``sm_fixes(fix, sample, predicted_n, C_nb, prior_cov_m2)`` gets the fix number,
its output sample, the predicted position (runs, 3) (m, NED about the truth), attitude
(runs, 3, 3) and horizontal prior position covariance (2, 2) (m^2), and returns the fixes
(runs, 2) (m, NED north/east), NaN where none (``scenematch.inloop.FixProvider``)."""


def _update(state: NominalState, sched: Schedule, event: int, truth: Truth, errors: _Errors,
            gate: float | None, accepted: np.ndarray, sm_fixes: SmFixes | None = None) -> NominalState:
    """The updates of one event (VO + baro, then SM), each ``dx = K y`` then inject.

    ``y`` is the predicted minus the measured observation (= H dx + noise); SM fixes
    failing the gate (or missing, with ``sm_fixes``) are recorded in ``accepted``
    (runs, fixes) and not applied.
    """
    stop, epoch, fix = sched.events[event], sched.vo_epoch[event], sched.sm_fix[event]
    true_n = truth.position_n[stop]
    if epoch >= 0:
        position_n = state.position_n(truth, stop)
        y = np.empty((len(position_n), 3))
        y[:, :2] = position_n[:, :2] + state.vo_error_m - (true_n[:2] + errors.vo_m[:, epoch])
        y[:, 2] = position_n[:, 2] - (true_n[2] + errors.baro_m[:, epoch])
        state = state.inject(_dot_rows(y, sched.K_vo[epoch]))
    if fix >= 0:
        if sm_fixes is None:
            y = state.position_n(truth, stop)[:, :2] - (true_n[:2] + errors.sm_m[:, fix])
        else:  # SM in the loop: fixes from the predicted state, NaN where none
            predicted_n = state.position_n(truth, stop)
            prior_cov = sched.S_sm[fix] - sched.noise.r_sm_m2 * np.eye(2)
            y = predicted_n[:, :2] - sm_fixes(fix, stop // truth.step_ratio, predicted_n, state.C_nb, prior_cov)
            accepted[:, fix] = np.all(np.isfinite(y), axis=1)
            y = np.where(accepted[:, fix, None], y, 0.0)
        dx = _dot_rows(y, sched.K_sm[fix])
        if gate is not None:
            limit = gate * np.sqrt(np.diag(sched.S_sm[fix]))
            accepted[:, fix] &= np.all(np.abs(y) <= limit, axis=1)
            dx = np.where(accepted[:, fix, None], dx, 0.0)
        elif sm_fixes is not None:
            dx = np.where(accepted[:, fix, None], dx, 0.0)
        state = state.inject(dx)
    return state


class _Record:
    """Output-sample history of a batch of runs: position errors and bias estimates."""

    def __init__(self, truth: Truth, state: NominalState, biases: bool):
        self.truth, self.ratio = truth, truth.step_ratio
        samples = len(truth.output_time_s)
        n_runs = len(state.position)
        self.error_n = np.full((n_runs, samples, 3), np.nan)  # every sample is written
        self.gyro = np.empty((n_runs, samples, 3)) if biases else None
        self.accel = np.empty((n_runs, samples, 3)) if biases else None
        self.at(state, 0)

    def inside(self, state: NominalState, segment, start: int, stop: int) -> None:
        """Output samples strictly inside the segment start..stop (no update there)."""
        first = -(-(start + 1) // self.ratio) * self.ratio
        inner = np.arange(first, stop, self.ratio)
        if len(inner):
            position_n = state.mechanization.position_n(segment.position[:, inner - start], self.truth, inner)
            self.error_n[:, inner // self.ratio] = position_n - self.truth.position_n[inner]
            if self.gyro is not None:
                self.gyro[:, inner // self.ratio] = state.gyro_bias_rps[:, None]
                self.accel[:, inner // self.ratio] = state.accel_bias_mps2[:, None]

    def at(self, state: NominalState, sample: int) -> None:
        """An IMU sample after its updates, if it is an output sample."""
        if sample % self.ratio == 0:
            j = sample // self.ratio
            self.error_n[:, j] = state.position_n(self.truth, sample) - self.truth.position_n[sample]
            if self.gyro is not None:
                self.gyro[:, j], self.accel[:, j] = state.gyro_bias_rps, state.accel_bias_mps2


def run(
    scenario: Scenario,
    truth: Truth,
    gyro_error: np.ndarray,
    accel_error: np.ndarray,
    runs: np.ndarray,
    record_biases: bool = False,
    sm_fixes: SmFixes | None = None,
) -> EskfResult:
    """Fly every run with the closed-loop ESKF: propagate, update, inject.

    Parameters
    ----------
    scenario : the scenario (sensors, fusion tuning, seed).
    truth : its truth trajectory (``experiments.montecarlo.truth_of``), which carries
        the mechanization.
    gyro_error, accel_error : (runs, imu steps, 3), rad and m/s, increment errors
        added to ``truth.delta_theta_b`` and ``truth.delta_v_b``.
    runs : run indices (they key the VO, baro and SM draws).
    record_biases : keep the bias estimates at every output sample.
    sm_fixes : SM fixes in the loop (:data:`SmFixes`) instead of the statistical model.
    """
    sched = schedule(scenario)
    runs = np.asarray(runs)
    errors = _Errors.draw(scenario, truth, runs)
    accepted = np.ones((len(runs), len(sched.S_sm)), dtype=bool)
    theta_meas, dv_meas = truth.mechanization.corrected_increments(
        truth.delta_theta_b + gyro_error, truth.delta_v_b + accel_error)
    state = NominalState.at_truth(truth, sched.noise, len(runs))
    record = _Record(truth, state, record_biases)
    steps = len(truth.delta_theta_b)
    ends = list(sched.events) + ([steps] if (not len(sched.events) or sched.events[-1] != steps) else [])
    start = 0
    for event, stop in enumerate(ends):
        state, segment = state.propagate(theta_meas[:, start:stop], dv_meas[:, start:stop], truth.imu_step_s)
        record.inside(state, segment, start, stop)
        if event < len(sched.events):
            state = _update(state, sched, event, truth, errors, scenario.fusion.sm_gate_sigma, accepted, sm_fixes)
        record.at(state, stop)
        start = stop
    return EskfResult(record.error_n, record.gyro, record.accel, state.vo_drift_mps, accepted)


def position_errors(
    scenario: Scenario, truth: Truth, gyro_error: np.ndarray, accel_error: np.ndarray, runs: np.ndarray
) -> np.ndarray:
    """Navigation position errors of the ESKF at the output samples, m, NED, (runs, samples, 3).

    See :func:`run` for the parameters.
    """
    return run(scenario, truth, gyro_error, accel_error, runs).position_error_n
