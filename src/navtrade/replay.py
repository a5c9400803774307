"""``navtrade replay``: a real IMU log through the INS and the ESKF, against the log's GNSS.

The flight controller's own samples (``sensor_combined``: gyro rad/s and specific force
m/s^2, body frame) drive the ``wgs84`` strapdown (real samples hold Earth rate and
gravity, so only the rotating-Earth mechanization fits them) inside the closed-loop ESKF
of :mod:`navtrade.fusion.eskf`: its nominal state, error dynamics, discretization and
injection, unchanged. What differs from a simulation is where the numbers come from:

Reference (the "truth")
    The log's GNSS fixes (``vehicle_gps_position`` or ``sensor_gps``, both PX4 field
    conventions, 3D fixes only) with the flight controller's attitude
    (``vehicle_attitude``), smoothed and resampled onto the IMU grid as a recorded
    trajectory (:func:`navtrade.recorded.flight`, smoothing sigma = the fixes' own white
    scatter, :func:`scatter_m`).
    Errors are "navtrade minus reference" in the reference's NED frame; the filter's F is
    linearized about the reference, as the simulator's is about its truth.
Time base
    Every topic is on the logger's microsecond clock (:mod:`navtrade.logs`); times here
    are seconds from the log's start timestamp. The replay runs over the reference's span
    inside the IMU's, rounded down to :data:`OUTPUT_STEP_S`.
IMU samples
    Resampled onto a uniform step ``h`` (the output step over the nearest whole number of
    IMU samples): the cumulative angle and velocity increments at the sample times are
    interpolated at ``t0 + k h`` and differenced, so no increment is lost or counted twice.
    A gap (an interval over :data:`navtrade.logs.IMU_GAP_FACTOR` median intervals) up to
    :data:`MAX_IMU_GAP_S` is bridged with the mean of the rates on either side, and the
    filter is told: the bridged step adds the variance of that guess (:func:`gap_noise`);
    a longer gap is refused.
Initial state
    The reference at its first sample: the GNSS position and velocity, the flight
    controller's attitude, zero bias compensation. Priors: the first fix's accuracy,
    :data:`VELOCITY_SIGMA_MPS`, :data:`TILT_SIGMA_DEG` / :data:`HEADING_SIGMA_DEG`, and the
    turn-on biases of the IMU model (``config.REPLAY_IMU_DEFAULT`` or ``--imu``).
Fixes
    Before ``gnss_denied_from_s``: every GNSS fix as a 3D position update at the IMU sample
    nearest its time, variance ``eph^2`` (horizontal), ``epv^2`` (vertical), floored at
    :data:`GNSS_ACCURACY_FLOOR_M`. After it: none, or scene-matching fixes every
    ``sm_interval_s`` (the first one interval after the denial), each the reference
    position plus an SM error drawn as the simulator draws it
    (:func:`navtrade.sensors.scene_matching.sm_errors`, seeded), horizontal only.

The PX4 estimate (``vehicle_global_position``, else ``vehicle_local_position``'s valid global
samples, :func:`navtrade.logs.read_local_position`) is compared with the same reference.
"""

from __future__ import annotations

import contextlib
import io
import math
from dataclasses import dataclass, replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from navtrade import earth, kinematics, logs, recorded
from navtrade.config import Replay, SceneMatching
from navtrade.errors import ScenarioError
from navtrade.logs import LogError
from navtrade.units import DEG, DPH, UG

OUTPUT_STEP_S = 0.1
"""Output sampling of the replay, s (a whole number of IMU steps)."""
MAX_IMU_GAP_S = 0.2
"""Longest IMU gap bridged, s. The tests' hardware logs lose 65 ms and 161 ms; beyond a
fifth of a second the rates of a vehicle in motion are no longer guessed from the samples
around the gap (a 2 rad/s^2 manoeuvre changes the rate by 0.4 rad/s over it)."""
MIN_OUTPUT_SAMPLES = 2
TILT_SIGMA_DEG = 1.0
"""Prior roll/pitch sigma of the flight controller's attitude at the start, deg."""
HEADING_SIGMA_DEG = 5.0
"""Prior heading sigma, deg (magnetometer heading of a small UAV)."""
VELOCITY_SIGMA_MPS = 0.2
"""Prior velocity sigma per axis, m/s (the reference's start velocity is a spline slope)."""
GNSS_ACCURACY_FLOOR_M = 0.1
"""Smallest GNSS sigma used: receivers (and PX4 SITL) report down to 0.3 m, never 0."""
UNREPORTED_ACCURACY_M = (2.5, 5.0)
"""eph, epv taken when a log does not report them, m (a single-frequency receiver)."""
SCATTER_FLOOR_M = 0.01
"""Smallest smoothing sigma of the reference, m (a simulator's GNSS may have none)."""
COVARIANCE_STEP_S = 0.02
"""Longest covariance prediction step, s: blocks of IMU steps (ending at every fix and output
sample) with F averaged over the block. F changes little in 20 ms and P is a linearization
anyway (PX4's EKF2 predicts it every 10 ms); at 250 Hz this discretizes five times fewer
matrices than one per IMU step, with the same sigma to about 1e-6 on the test logs (tested)."""
REPLAY_TOPICS = ("sensor_combined", *logs.GNSS_TOPICS, "vehicle_attitude", "vehicle_local_position", "vehicle_global_position")
"""Every ULog topic a replay reads (parsed once: :func:`navtrade.logs.one_parse`)."""
_CHUNK_STEPS = 2048  # IMU steps whose F are built at once (bounds memory)


# ---------------------------------------------------------------------------------- the IMU


def uniform_increments(imu: logs.ImuLog, t0_s: float, step_s: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Gyro (rad) and accelerometer (m/s) increments over ``[t0 + k h, t0 + (k + 1) h]``,
    body frame, each (steps, 3), from the log's samples.

    Sample k covers the time since the previous sample (the logger's clock is the time
    base); after a gap only its own integration interval, and the lost rest of the gap
    gets the mean of the rates on either side.
    """
    t = imu.time_s
    span = np.concatenate([[imu.interval_s[0]], np.diff(t)])
    gap = span > logs.IMU_GAP_FACTOR * np.median(span[1:])
    gap[0] = False
    own = np.where(gap, np.minimum(imu.interval_s, span), span)
    lost = span - own
    times = np.concatenate([[t[0] - span[0]], t])
    grid = t0_s + np.arange(steps + 1) * step_s
    out = []
    for rate in (imu.angular_rate_b_radps, imu.specific_force_b_mps2):
        previous = np.concatenate([rate[:1], rate[:-1]])
        cumulative = np.concatenate([np.zeros((1, 3)), np.cumsum(rate * own[:, None] + 0.5 * (previous + rate) * lost[:, None], axis=0)])
        at_grid = np.column_stack([np.interp(grid, times, cumulative[:, i]) for i in range(3)])
        out.append(np.diff(at_grid, axis=0))
    return out[0], out[1]


def gap_noise(imu: logs.ImuLog, t0_s: float, step_s: float, steps: int, n_states: int) -> dict[int, np.ndarray]:
    """Extra process noise (n, n) at the IMU steps that bridge a gap, by step index.

    The lost part T of a gap is filled with the mean of the rates around it; the true
    rate differs from that by about half of how much the log's rate changes over T
    (``s(T)``: the standard deviation of ``w(t + T) - w(t)`` over the log's samples, the
    largest axis). So the bridged angle and velocity increments get the variances
    ``(s_gyro(T) T / 2)^2`` and ``(s_accel(T) T / 2)^2`` on every axis of phi and dv.
    """
    from navtrade.fusion.eskf import ATT, VEL

    t = imu.time_s
    median = float(np.median(np.diff(t)))
    noise = {}
    for start, length in zip(imu.gaps.start_s, imu.gaps.length_s):
        end = start + length
        if end <= t0_s or start >= t0_s + steps * step_s:
            continue
        lost = length - median
        lag = max(1, round(length / median))
        Q = np.zeros((n_states, n_states))
        for states, rate in ((ATT, imu.angular_rate_b_radps), (VEL, imu.specific_force_b_mps2)):
            change = float(np.max(np.std(rate[lag:] - rate[:-lag], axis=0))) if len(rate) > lag else 0.0
            Q[states, states] = (0.5 * change * lost) ** 2 * np.eye(3)
        k = min(steps - 1, max(0, int((end - t0_s) / step_s)))
        noise[k] = noise.get(k, 0.0) + Q
    return noise


def _check_gaps(imu: logs.ImuLog, t0_s: float, t1_s: float) -> None:
    inside = (imu.gaps.start_s + imu.gaps.length_s > t0_s) & (imu.gaps.start_s < t1_s) & (imu.gaps.length_s > MAX_IMU_GAP_S)
    if inside.any():
        i = int(np.argmax(inside))
        raise LogError(f"{imu.source}: {imu.gaps.length_s[i] * 1e3:.0f} ms without IMU samples after t = {imu.gaps.start_s[i]:.3f} s: "
                       f"a replay bridges gaps of at most {MAX_IMU_GAP_S * 1e3:.0f} ms")


# ---------------------------------------------------------------------------------- the reference


def reference_truth(record: logs.TrajectoryLog, sigma_m: float, step_s: float, steps: int):
    """The ``wgs84`` truth of a record on the IMU grid ``record.time_s[0] + k step_s``
    (``steps`` steps, output every :data:`OUTPUT_STEP_S`), starting on its smoothed track."""
    from navtrade.mechanization import MECHANIZATIONS
    from navtrade.trajectory import Truth, chained_increments

    C_nb, velocity_n, start = recorded.flight(record, sigma_m, steps * step_s, step_s)
    C_nb, velocity_n, delta_theta_b, delta_u_b = chained_increments(C_nb, velocity_n)
    position_n = kinematics.trapezoid_positions(np.array([0.0, 0.0, -start[2]]), velocity_n, step_s)
    flight = Truth(
        imu_step_s=step_s, step_ratio=round(OUTPUT_STEP_S / step_s), time_s=np.arange(steps + 1) * step_s,
        C_nb=C_nb, position_n=position_n, velocity_n=velocity_n, velocity0_b=C_nb[0].T @ velocity_n[0],
        delta_theta_b=delta_theta_b, delta_v_b=delta_u_b, mechanization=MECHANIZATIONS["kinematic"],
    )
    origin = SimpleNamespace(initial_latitude_deg=math.degrees(start[0]), initial_longitude_deg=math.degrees(start[1]),
                             initial_position_m=[0.0, 0.0, -float(start[2])])
    return MECHANIZATIONS["wgs84"].ideal_truth(flight, origin)


def scatter_m(record: logs.TrajectoryLog) -> float:
    """The white scatter of a record's positions, m: ``1.4826 median|d2| / sqrt(6)`` of the
    second differences ``d2`` of each NED axis (white noise of sigma s gives ``var d2 = 6 s^2``;
    the motion adds ``a dt^2``, millimetres at GNSS rates), the largest axis, at least
    :data:`SCATTER_FLOOR_M`. The reference spline's smoothing sigma."""
    lat, lon = np.radians(record.latitude_deg), np.unwrap(np.radians(record.longitude_deg))
    ned = earth.local_ned_m(lat, lon, record.altitude_m, lat[0], lon[0], record.altitude_m[0])
    d2 = np.diff(ned, n=2, axis=0)
    return max(float(np.max(1.4826 * np.median(np.abs(d2), axis=0) / math.sqrt(6.0))), SCATTER_FLOOR_M)


# ---------------------------------------------------------------------------------- the filter


def noise_model(options: Replay, step_s: float, accuracy0_m: tuple[float, float]):
    """The ESKF's :class:`navtrade.fusion.eskf.NoiseModel` for a replay: the IMU model's
    densities and in-run biases, the replay's priors (module docstring), no VO."""
    from navtrade.fusion import eskf
    from navtrade.sensors import imu as imu_model
    from navtrade.sensors.datasheets import resolve_terms

    terms = resolve_terms(options.imu)
    stats = imu_model.increment_statistics(options.imu, step_s)
    gauss_markov = eskf._gauss_markov(terms)
    horizontal_m, vertical_m = accuracy0_m
    sigma = [
        [horizontal_m, horizontal_m, vertical_m],
        [VELOCITY_SIGMA_MPS] * 3,
        [TILT_SIGMA_DEG * DEG, TILT_SIGMA_DEG * DEG, HEADING_SIGMA_DEG * DEG],
        [max(terms.gyro_bias_dph * DPH, eskf._GYRO_BIAS_SIGMA_FLOOR_RPS)] * 3,
        [max(terms.accel_bias_ug * UG, eskf._ACCEL_BIAS_SIGMA_FLOOR_MPS2)] * 3,
        [eskf._VO_ERROR_SIGMA_M] * 2,  # VO states: unused, decoupled, kept at their floors
        [eskf._VO_DRIFT_SIGMA_FLOOR_MPS] * 2,
    ]
    if gauss_markov is not None:
        sigma += [[gauss_markov[0][0]] * 3, [gauss_markov[1][0]] * 3]
    sm_sigma_m = 0.0 if options.sm_accuracy_m is None else options.sm_accuracy_m / math.sqrt(12.0)
    return eskf.NoiseModel(
        gyro_psd=stats.gyro_psd, accel_psd=stats.accel_psd, vo_psd_m2ps=0.0, vo_drift_psd_m2ps3=0.0,
        # a real sensor has no known mean error: the compensation starts at zero
        gyro_uniform_mean_rps=0.0, accel_uniform_mean_mps2=0.0, vo_drift_mean_mps=0.0,
        p0=np.concatenate(sigma) ** 2, r_vo_m2=eskf.MEASUREMENT_VARIANCE_FLOOR_M2,
        r_baro_m2=eskf.MEASUREMENT_VARIANCE_FLOOR_M2, r_sm_m2=sm_sigma_m**2 + eskf.MEASUREMENT_VARIANCE_FLOOR_M2,
        gauss_markov=gauss_markov,
    )


@dataclass(frozen=True)
class Fixes:
    """Position fixes of a replay, in update order.

    Attributes
    ----------
    sample : ndarray, shape (fixes,), IMU sample index each applies at.
    position_n : list of ndarray, shape (3,) (GNSS) or (2,) (SM), m, NED in the
        reference's frame (``truth.position_n``).
    variance_m2 : list of ndarray, the measurement variances per axis, m^2.
    kind : ndarray, shape (fixes,), ``"gnss"`` or ``"sm"``.
    """

    sample: np.ndarray
    position_n: list
    variance_m2: list
    kind: np.ndarray


def _accuracy(gnss: logs.GnssLog) -> tuple[np.ndarray, np.ndarray]:
    reported = (gnss.horizontal_accuracy_m, gnss.vertical_accuracy_m)
    return tuple(np.full(len(gnss.time_s), default) if values is None else np.maximum(values, GNSS_ACCURACY_FLOOR_M)
                 for values, default in zip(reported, UNREPORTED_ACCURACY_M))


def fixes(truth, gnss: logs.GnssLog, t0_s: float, options: Replay) -> Fixes:
    """The GNSS fixes before the denial, then the simulated SM fixes (module docstring)."""
    from navtrade.fusion.eskf import MEASUREMENT_VARIANCE_FLOOR_M2
    from navtrade.sensors import scene_matching

    h, steps = truth.imu_step_s, len(truth.delta_theta_b)
    end_s = t0_s + steps * h
    denied_s = math.inf if options.gnss_denied_from_s is None else options.gnss_denied_from_s
    eph, epv = _accuracy(gnss)
    use = (gnss.time_s > t0_s) & (gnss.time_s <= end_s) & (gnss.time_s < denied_s)
    sample = np.clip(np.rint((gnss.time_s[use] - t0_s) / h).astype(int), 1, steps)
    sample, first = np.unique(sample, return_index=True)  # two fixes within one IMU step: the first
    geodetic = np.column_stack([np.radians(gnss.latitude_deg), np.radians(gnss.longitude_deg), gnss.altitude_m])[use][first]
    position_n = list(truth.mechanization.position_n(geodetic, truth, sample))
    variance = list(np.column_stack([eph, eph, epv])[use][first] ** 2)
    kind = ["gnss"] * len(sample)
    if options.sm_interval_s is not None:
        times = denied_s + options.sm_interval_s * np.arange(1, math.floor((end_s - denied_s) / options.sm_interval_s + 1e-9) + 1)
        times = times[times > t0_s]
        sm_sample = np.clip(np.rint((times - t0_s) / h).astype(int), 1, steps)
        sm = SceneMatching(interval_s=options.sm_interval_s, accuracy_m=options.sm_accuracy_m)
        errors = scene_matching.sm_errors(sm, np.arange(len(times)), len(times), options.seed, np.array([0]))[0]
        r_m2 = (scene_matching.sm_sigma_m(sm) ** 2 + MEASUREMENT_VARIANCE_FLOOR_M2) * np.ones(2)
        sample = np.concatenate([sample, sm_sample])
        position_n += list(truth.position_n[sm_sample, :2] + errors)
        variance += [r_m2] * len(times)
        kind += ["sm"] * len(times)
    return Fixes(np.asarray(sample, dtype=int), position_n, variance, np.array(kind, dtype=object))


def _block_matrices(truth, model, Qc: np.ndarray, edges: np.ndarray, extra_noise: dict[int, np.ndarray]):
    """Phi and Qd (blocks, n, n) of the covariance blocks ``edges[i]..edges[i + 1]`` (IMU steps
    of one chunk), F averaged over each block's steps; ``extra_noise`` added to the block that
    holds its step."""
    from navtrade.fusion import eskf

    h = truth.imu_step_s
    F = eskf.system_matrices(truth, int(edges[0]), int(edges[-1]), model.gauss_markov)
    lengths = np.diff(edges)
    mean_F = np.add.reduceat(F, edges[:-1] - edges[0], axis=0) / lengths[:, None, None]
    n = F.shape[-1]
    Phi, Qd = np.empty((len(lengths), n, n)), np.empty((len(lengths), n, n))
    for length in np.unique(lengths):  # one discretization per block length (a few)
        same = lengths == length
        Phi[same], Qd[same] = eskf.discretize(mean_F[same], Qc, length * h)
    for k, Q in extra_noise.items():
        if edges[0] <= k < edges[-1]:
            Qd[np.searchsorted(edges, k, side="right") - 1] += Q
    return Phi, Qd


def run_filter(truth, delta_theta_b: np.ndarray, delta_v_b: np.ndarray, model, fixes: Fixes,
               extra_noise: dict[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The closed-loop ESKF on measured increments (steps, 3) (rad, m/s, body).

    The nominal state is propagated on the increments; the covariance ``P = Phi P Phi' + Qd``
    over blocks of at most :data:`COVARIANCE_STEP_S` (ending at every fix and output sample;
    ``extra_noise`` added at bridged gaps); at each fix the Joseph-form update and
    ``dx = K (predicted - fix)`` injected (:meth:`navtrade.fusion.eskf.NominalState.inject`);
    the nominal state runs in the ESKF's compiled loop, stopping at every fix.

    Returns
    -------
    error_n : ndarray, shape (output samples, 3), m, NED, navigation minus reference.
    sigma_n : ndarray, shape (output samples, 3), m, NED, the filter's position sigma
        (posterior where a fix was applied).
    """
    from navtrade.fusion import eskf, kalman

    h, ratio, steps = truth.imu_step_s, truth.step_ratio, len(delta_theta_b)
    Qc = eskf.continuous_noise(model)
    P = np.diag(model.p0)
    n = len(model.p0)
    state = eskf.NominalState(truth, model, 1, delta_theta_b, delta_v_b, None)  # measured increments
    sigma = np.empty((steps // ratio + 1, 3))
    sigma[0] = np.sqrt(np.diag(P)[:3])
    every = max(1, round(COVARIANCE_STEP_S / h))
    edges = np.unique(np.concatenate([np.arange(0, steps, every), np.arange(0, steps, ratio), np.arange(0, steps, _CHUNK_STEPS),
                                      fixes.sample, [steps]]).astype(int))
    fix_at = {int(sample): i for i, sample in enumerate(fixes.sample)}
    stops = sorted(s for s in fix_at if 0 < s <= steps)  # where the nominal state stops (the loop never stops at 0)
    updates = eskf.Updates.none(stops + ([] if stops and stops[-1] == steps else [steps]), n, 1)
    event = 0
    for first in range(0, steps, _CHUNK_STEPS):
        chunk = edges[(edges >= first) & (edges <= min(first + _CHUNK_STEPS, steps))]
        Phi, Qd = _block_matrices(truth, model, Qc, chunk, extra_noise)
        for stop, Phi_b, Qd_b in zip(chunk[1:], Phi, Qd):
            P = kalman.predict(P, Phi_b, Qd_b)
            if stop % ratio == 0:
                sigma[stop // ratio] = np.sqrt(np.diag(P)[:3])
            if stop not in fix_at:
                continue
            state.advance(updates, event, event + 1, pause=True)
            fix, variance = fixes.position_n[fix_at[stop]], fixes.variance_m2[fix_at[stop]]
            H = np.zeros((len(fix), n))
            H[:, : len(fix)] = np.eye(len(fix))
            K, P, _ = kalman.correct(P, H, np.diag(variance))
            y = state.predicted_n[:, : len(fix)] - fix
            state.inject(y @ K.T)
            if stop % ratio == 0:
                sigma[stop // ratio] = np.sqrt(np.diag(P)[:3])
            state.advance(updates, event, event + 1, resume=True)
            event += 1
    state.advance(updates, event, len(updates.ends))  # after the last fix
    return state.error_n[0], sigma


# ---------------------------------------------------------------------------------- the result


@dataclass(frozen=True)
class ReplayResult:
    """A replayed log at the output samples.

    Attributes
    ----------
    source : the log file.
    time_s : ndarray, shape (samples,), s from the log's start timestamp.
    reference_geodetic : ndarray, shape (samples, 3), latitude deg, longitude deg,
        altitude m: the smoothed GNSS track.
    error_n : ndarray, shape (samples, 3), m, NED, navtrade minus reference.
    sigma_n : ndarray, shape (samples, 3), m, NED, the filter's 1-sigma position bound.
    px4_error_n : ndarray, shape (samples, 3), m, NED, the flight controller's estimate
        minus reference; NaN where it has none (None when the log has no usable one).
    options : the replay options.
    imu_samples, imu_rate_hz : IMU samples replayed and their median rate, Hz.
    gaps_bridged, longest_gap_s : IMU gaps inside the replay, and the longest, s.
    gnss_fixes, sm_fixes : fixes applied.
    px4_source : the topic the PX4 estimate comes from.
    notes : one-line remarks (a missing PX4 estimate, ...).
    """

    source: str
    time_s: np.ndarray
    reference_geodetic: np.ndarray
    error_n: np.ndarray
    sigma_n: np.ndarray
    px4_error_n: np.ndarray | None
    options: Replay
    imu_samples: int
    imu_rate_hz: float
    gaps_bridged: int
    longest_gap_s: float
    gnss_fixes: int
    sm_fixes: int
    px4_source: str | None = None
    notes: tuple[str, ...] = ()

    @property
    def denied(self) -> np.ndarray:
        """(samples,) bool, samples at or after the GNSS denial."""
        denied_s = self.options.gnss_denied_from_s
        return np.zeros(len(self.time_s), bool) if denied_s is None else self.time_s >= denied_s

    def geodetic(self, error_n: np.ndarray) -> np.ndarray:
        """Latitude deg, longitude deg, altitude m (samples, 3) of the reference plus NED errors (samples, 3), m."""
        lat = np.radians(self.reference_geodetic[:, 0])
        height = self.reference_geodetic[:, 2]
        meridian, prime_vertical = earth.radii_m(lat)
        return np.column_stack([
            self.reference_geodetic[:, 0] + np.degrees(error_n[:, 0] / (meridian + height)),
            self.reference_geodetic[:, 1] + np.degrees(error_n[:, 1] / ((prime_vertical + height) * np.cos(lat))),
            height - error_n[:, 2],
        ])

    def metrics(self) -> dict:
        """Mean and max horizontal error before and after the denial (navtrade and PX4),
        the fraction of samples whose north and east errors are both within 3 sigma (and
        whose down error is)."""
        def phase(error_n, where):
            horizontal = np.hypot(error_n[where, 0], error_n[where, 1])
            horizontal = horizontal[np.isfinite(horizontal)]
            if not len(horizontal):
                return {"mean_horizontal_error_m": math.nan, "max_horizontal_error_m": math.nan, "samples": 0}
            return {"mean_horizontal_error_m": float(horizontal.mean()), "max_horizontal_error_m": float(horizontal.max()),
                    "samples": int(len(horizontal))}

        within = np.all(np.abs(self.error_n[:, :2]) <= 3.0 * self.sigma_n[:, :2], axis=1)
        denied = self.denied
        after = float(within[denied].mean()) if denied.any() else math.nan
        o = self.options
        out = {
            "log": self.source,
            "duration_s": float(self.time_s[-1] - self.time_s[0]),
            "start_s": float(self.time_s[0]),
            "imu_samples": self.imu_samples,
            "imu_rate_hz": self.imu_rate_hz,
            "imu_gaps_bridged": self.gaps_bridged,
            "longest_imu_gap_s": self.longest_gap_s,
            "gnss_denied_from_s": o.gnss_denied_from_s,
            "sm_interval_s": o.sm_interval_s,
            "sm_accuracy_m": o.sm_accuracy_m,
            "gnss_fixes_used": self.gnss_fixes,
            "sm_fixes_used": self.sm_fixes,
            "navtrade": {
                "before_denial": phase(self.error_n, ~denied),
                "after_denial": phase(self.error_n, denied),
                "within_3sigma_fraction": float(within.mean()),
                "within_3sigma_fraction_after_denial": after,
                "within_3sigma_fraction_down": float(np.mean(np.abs(self.error_n[:, 2]) <= 3.0 * self.sigma_n[:, 2])),
                "final_horizontal_3sigma_m": float(3.0 * np.hypot(*self.sigma_n[-1, :2])),
            },
            "px4": None if self.px4_error_n is None else {
                "source": self.px4_source,
                "before_denial": phase(self.px4_error_n, ~denied), "after_denial": phase(self.px4_error_n, denied),
            },
            "notes": list(self.notes),
        }
        return out

    def columns(self) -> dict[str, np.ndarray]:
        """The timeseries as named columns (units and frames in the names)."""
        cols = {"time_s": self.time_s}
        px4 = self.px4_error_n if self.px4_error_n is not None else np.full_like(self.error_n, np.nan)
        for who, values in (("reference", self.reference_geodetic), ("navtrade", self.geodetic(self.error_n)), ("px4", self.geodetic(px4))):
            for i, name in enumerate(("latitude_deg", "longitude_deg", "altitude_m")):
                cols[f"{who}_{name}"] = values[:, i]
        for who, values in (("navtrade_error", self.error_n), ("px4_error", px4), ("sigma3", 3.0 * self.sigma_n)):
            for i, axis in enumerate(("north", "east", "down")):
                cols[f"{who}_{axis}_m"] = values[:, i]
        cols["gnss_denied"] = self.denied.astype(int)
        return cols

    def csv_text(self) -> str:
        cols = self.columns()
        buffer = io.StringIO()
        buffer.write(",".join(cols) + "\n")
        formats = ["%.4f" if k == "time_s" else "%d" if k == "gnss_denied" else "%.9f" if k.endswith("_deg") else "%.4f" for k in cols]
        np.savetxt(buffer, np.column_stack(list(cols.values())), delimiter=",", fmt=formats)
        return buffer.getvalue()

    def to_dataset(self):
        """The timeseries as an ``xarray.Dataset`` over ``time_s`` (attributes: the options)."""
        import xarray as xr

        cols = self.columns()
        time = cols.pop("time_s")
        attrs = {"log": self.source, "gnss_denied_from_s": _attr(self.options.gnss_denied_from_s),
                 "sm_interval_s": _attr(self.options.sm_interval_s), "sm_accuracy_m": _attr(self.options.sm_accuracy_m)}
        return xr.Dataset({k: ("time_s", v) for k, v in cols.items()}, coords={"time_s": time}, attrs=attrs)

    def title(self) -> str:
        o = self.options
        denial = "GNSS throughout" if o.gnss_denied_from_s is None else f"GNSS denied from {o.gnss_denied_from_s:g} s"
        after = "" if o.gnss_denied_from_s is None else (
            f", SM every {o.sm_interval_s:g} s, accuracy {o.sm_accuracy_m:g} m" if o.sm_interval_s else ", no fixes after")
        return f"{Path(self.source).name}: {denial}{after}"


def _attr(value: float | None) -> float:
    return math.nan if value is None else float(value)  # netCDF attributes have no None


def figure(result: ReplayResult):
    """North and east error magnitude against time (navtrade, PX4) under the filter's 3-sigma
    bound, on a log scale (centimetres with fixes, metres without: both readable)."""
    from navtrade import plots  # noqa: F401 - the Agg backend

    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    for ax, i, axis in zip(axes, (0, 1), ("north", "east")):
        ax.plot(result.time_s, 3.0 * result.sigma_n[:, i], color="tab:green", ls="--", lw=1.0, label="navtrade 3-sigma bound")
        ax.plot(result.time_s, np.abs(result.error_n[:, i]), color="tab:green", lw=1.0, label="navtrade (INS + ESKF)")
        if result.px4_error_n is not None:
            ax.plot(result.time_s, np.abs(result.px4_error_n[:, i]), color="tab:gray", lw=1.0, label="PX4 estimate")
        if result.options.gnss_denied_from_s is not None:
            ax.axvline(result.options.gnss_denied_from_s, color="k", ls=":", lw=1.0, label="GNSS denied")
        ax.set_yscale("log")
        ax.set_ylim(bottom=1e-3)  # below a millimetre nothing here is resolved
        ax.set_ylabel(f"|{axis} error| vs GNSS [m]")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8, loc="upper left")
    axes[1].set_xlabel("time since log start [s]")
    axes[0].set_title(result.title(), fontsize=10)
    return fig


# ---------------------------------------------------------------------------------- the replay


def _px4_estimate(path: Path, truth, t0_s: float) -> tuple[np.ndarray | None, str]:
    """The flight controller's estimate minus the reference (samples, 3), m, NED, NaN outside
    its span, and where it came from: ``vehicle_global_position``, else the valid global
    samples of ``vehicle_local_position``; None and why where the log has neither."""
    try:
        px4 = logs.read_trajectory(path, "vehicle_global_position")
    except LogError as err:
        try:
            px4 = logs.read_local_position(path)
        except LogError as local_err:
            why = [str(e).removeprefix(f"{path}: ") for e in (err, local_err)]
            return None, f"no PX4 estimate compared ({why[0]}; {why[1]})"
    samples = np.arange(0, len(truth.time_s), truth.step_ratio)
    time_s = t0_s + truth.time_s[samples]
    inside = (time_s >= px4.time_s[0]) & (time_s <= px4.time_s[-1])
    geodetic = np.column_stack([np.interp(time_s, px4.time_s, x) for x in
                                (np.radians(px4.latitude_deg), np.unwrap(np.radians(px4.longitude_deg)), px4.altitude_m)])
    error = truth.mechanization.position_n(geodetic, truth, samples) - truth.position_n[samples]
    error[~inside] = np.nan
    return error, px4.source.removeprefix(f"{path}: ").split(",")[0]


@contextlib.contextmanager
def _one_thread():
    """numba's compiled strapdown on one thread: a replay is one run, so its parallel loop has
    nothing to share out, and waking the OpenMP team for each segment between two fixes cost
    19 ms a call on the loaded 2-core machine against 4 us on one thread."""
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(before)


def replay(path: str | Path, options: Replay) -> ReplayResult:
    """Replay a PX4 ULog: its IMU through the INS + ESKF, GNSS fixes until the denial, then
    simulated SM fixes or none (module docstring). Refuses an unusable log with :class:`LogError`."""
    path = Path(path)
    if path.suffix.lower() != ".ulg":
        raise LogError(f"{path}: a replay reads a PX4 ULog (.ulg) with sensor_combined, GNSS fixes and vehicle_attitude")
    with logs.one_parse(path, REPLAY_TOPICS):
        return _replay(path, options)


def _replay(path: Path, options: Replay) -> ReplayResult:
    imu = logs.read_imu(path)
    gnss = logs.read_gnss(path)
    record = logs.read_trajectory(path, gnss.topic)
    if record.attitude_deg is None:
        raise LogError(f"{path}: no vehicle_attitude topic: a replay starts from the flight controller's attitude")
    keep = (record.time_s >= imu.time_s[0]) & (record.time_s <= imu.time_s[-1])
    if keep.sum() < logs.MIN_TRAJECTORY_SAMPLES:
        raise LogError(f"{path}: {int(keep.sum())} GNSS fixes with attitude inside the IMU's span "
                       f"({imu.time_s[0]:.3f} s to {imu.time_s[-1]:.3f} s): a replay needs {logs.MIN_TRAJECTORY_SAMPLES}")
    record = replace(record, **{k: getattr(record, k)[keep] for k in ("time_s", "latitude_deg", "longitude_deg", "altitude_m")},
                     attitude_deg=None if record.attitude_deg is None else record.attitude_deg[keep],
                     velocity_n_mps=None if record.velocity_n_mps is None else record.velocity_n_mps[keep])
    rate_hz = imu.rate_hz
    ratio = max(1, round(OUTPUT_STEP_S * rate_hz))
    h = OUTPUT_STEP_S / ratio
    t0 = float(record.time_s[0])
    outputs = math.floor((record.time_s[-1] - t0) / OUTPUT_STEP_S + 1e-9)
    if outputs + 1 < MIN_OUTPUT_SAMPLES:
        raise LogError(f"{path}: the GNSS and IMU records overlap for {record.time_s[-1] - t0:.3f} s: a replay needs "
                       f"at least {(MIN_OUTPUT_SAMPLES - 1) * OUTPUT_STEP_S:g} s")
    steps = outputs * ratio
    end_s = t0 + steps * h
    denied_s = options.gnss_denied_from_s
    if denied_s is not None and denied_s >= end_s:
        raise ScenarioError(f"--gnss-denied-from = {denied_s:g}: at or after the replay's end, {end_s:.3f} s "
                            f"(it runs from {t0:.3f} s, s since the log's start)")
    _check_gaps(imu, t0, end_s)
    eph, epv = _accuracy(gnss)
    first = int(np.argmin(np.abs(gnss.time_s - t0)))
    sigma_m = scatter_m(record)
    truth = reference_truth(record, sigma_m, h, steps)
    delta_theta_b, delta_v_b = uniform_increments(imu, t0, h, steps)
    model = noise_model(options, h, (float(eph[first]), float(epv[first])))
    found = fixes(truth, gnss, t0, options)
    with _one_thread():
        error_n, sigma_n = run_filter(truth, delta_theta_b, delta_v_b, model, found, gap_noise(imu, t0, h, steps, len(model.p0)))
    px4_error_n, px4_source = _px4_estimate(path, truth, t0)
    notes = (px4_source,) if px4_error_n is None else ()
    if denied_s is not None and denied_s <= t0:
        notes += (f"GNSS denied from {denied_s:g} s, before the replay starts ({t0:.3f} s): no GNSS fix is used",)
    in_replay = (imu.gaps.start_s + imu.gaps.length_s > t0) & (imu.gaps.start_s < t0 + steps * h)
    return ReplayResult(
        source=str(path), time_s=t0 + truth.output_time_s,
        reference_geodetic=np.column_stack([np.degrees(truth.position_geodetic[:: ratio, :2]), truth.position_geodetic[:: ratio, 2]]),
        error_n=error_n, sigma_n=sigma_n, px4_error_n=px4_error_n, options=options,
        imu_samples=int(np.sum((imu.time_s > t0) & (imu.time_s <= t0 + steps * h))), imu_rate_hz=float(rate_hz),
        gaps_bridged=int(in_replay.sum()), longest_gap_s=float(imu.gaps.length_s[in_replay].max(initial=0.0)),
        gnss_fixes=int(np.sum(found.kind == "gnss")), sm_fixes=int(np.sum(found.kind == "sm")),
        px4_source=None if px4_error_n is None else px4_source, notes=notes,
    )
