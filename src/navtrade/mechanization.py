"""Strapdown mechanizations as objects, one per ``ins.mechanization``.

A mechanization is everything that differs between the INS variants, said once and
shared by the truth generator, the free INS (:mod:`navtrade.ins`) and the ESKF
(:mod:`navtrade.fusion.eskf`) - the role of a ProcessModel in navlie:

``ideal_truth(flight, trajectory)``
    the flight with the increments an ideal IMU gives on this mechanization's Earth
    (``Truth.delta_theta_b``, ``Truth.delta_v_b``);
``initial_state(truth)``
    attitude, velocity and position at the first sample, in the mechanization's own
    velocity frame (:attr:`velocity_frame`) and position coordinates;
``propagate(...)``, ``navigate(...)``
    the compiled discrete update on measured increments, batched over leading axes, or on
    the truth's ideal increments plus an IMU error model;
``position_n(...)``, ``correct_position(...)``
    from and to its position coordinates in NED metres about the truth;
``error_dynamics(truth, start, stop)``
    the ESKF's continuous error dynamics F for the INS part of the error state
    ``[dp_n, dv, phi_n, dbg_b, dba_b]`` (indices 0:15), linearized about the truth.

:data:`MECHANIZATIONS` is the one list of mechanizations; the configuration's
allowed values derive from it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np

import navtrade.earth as earth
import navtrade.kinematics as kinematics

# ``Truth`` (navtrade.trajectory), ``Trajectory`` (navtrade.config) and ``IncrementErrors``
# (navtrade.sensors.imu) are named in annotations only: the configuration imports this
# module, which must not import them back.

INS_STATES = 15
"""Error states a mechanization's F covers: dp (0:3), dv (3:6), phi (6:9), dbg (9:12), dba (12:15)."""
_POS, _VEL, _ATT, _BG, _BA = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)


def skew(v: np.ndarray) -> np.ndarray:
    """``[v x]`` for v of shape (..., 3): ``skew(a) @ b == cross(a, b)``, shape (..., 3, 3)."""
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


@dataclass(frozen=True)
class Strapdown:
    """A navigation solution at IMU samples ``0, every, 2 every, ...`` (leading axes, e.g.
    runs, then ``out = steps // every + 1`` samples; ``every = 1``: all ``steps + 1``).

    Attributes
    ----------
    C_nb : ndarray, shape (..., out, 3, 3), body-to-NED (None when only positions were asked for).
    velocity : ndarray, shape (..., out, 3), m/s, the mechanization's velocity
        state (body frame for ``kinematic``, NED otherwise), or None.
    velocity_n : ndarray, shape (..., out, 3), m/s, NED, or None.
    position : ndarray, shape (..., out, 3), the mechanization's position
        coordinates (NED metres for the flat-earth mechanizations).
    """

    C_nb: np.ndarray | None
    velocity: np.ndarray | None
    velocity_n: np.ndarray | None
    position: np.ndarray


class Mechanization(ABC):
    """One strapdown mechanization (see the module docstring for the contract)."""

    name: ClassVar[str]
    velocity_frame: ClassVar[str]
    """``"b"`` or ``"n"``: the frame of the velocity state and of the dv error states."""
    kernel: ClassVar[str | None] = None
    """The compiled loop of :mod:`navtrade._strapdown` that is :meth:`propagate`, if any."""
    positions_n: ClassVar[bool] = True
    """The loop's positions are NED metres (flat earth), so position minus truth is the error."""

    @abstractmethod
    def ideal_truth(self, flight: Truth, trajectory: Trajectory) -> Truth:
        """The flight (kinematic increments, ``trajectory.generate``) with this mechanization's ideal increments."""

    @abstractmethod
    def initial_state(self, truth: Truth) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """True attitude (3, 3), velocity (3,) and position (3,) at sample 0."""

    def navigate(self, truth: Truth, errors: IncrementErrors, every: int = 1, attitude: bool = True,
                 reference_n: np.ndarray | None = None) -> Strapdown:
        """The INS from the true initial state on the truth's ideal increments plus the IMU
        errors of ``errors`` (runs of :class:`navtrade.sensors.imu.IncrementErrors`), at every
        ``every``-th sample, (runs, out, ...); ``attitude`` False: positions only. The compiled
        loop adds the errors itself: no (runs, steps, 3) error array exists. ``reference_n``
        (out, 3): positions minus it (see :mod:`navtrade._strapdown`)."""
        C_nb0, velocity0, position0 = self.initial_state(truth)
        return _compiled(self.kernel, C_nb0, velocity0, position0, truth.delta_theta_b, truth.delta_v_b,
                         truth.imu_step_s, every, errors, attitude, reference_n)

    @abstractmethod
    def propagate(
        self, C_nb0: np.ndarray, velocity0: np.ndarray, position0: np.ndarray,
        delta_theta_b: np.ndarray, delta_v_b: np.ndarray, step_s: float, every: int = 1,
    ) -> Strapdown:
        """Integrate measured increments (..., steps, 3) (rad, m/s) from a state (..., 3, 3),
        (..., 3), (..., 3); the solution at every ``every``-th sample (:class:`Strapdown`)."""

    def position_n(self, position: np.ndarray, truth: Truth, samples) -> np.ndarray:
        """Positions (..., len(samples), 3) as NED metres such that ``minus truth.position_n[samples]``
        is the position error (flat earth: the position itself)."""
        return position

    def correct_position(self, position: np.ndarray, dp_n: np.ndarray) -> np.ndarray:
        """Remove an estimated NED position error dp_n (runs, 3), m, from positions (runs, 3)."""
        return position - dp_n

    @abstractmethod
    def error_dynamics(self, truth: Truth, start: int, stop: int) -> np.ndarray:
        """F (stop - start, 15, 15) of IMU steps ``start..stop-1``, linearized about the truth at mid-step."""

    @staticmethod
    def _mid_C(truth: Truth, start: int, stop: int) -> np.ndarray:
        return kinematics.half_step_C(truth.C_nb[start : stop + 1], truth.delta_theta_b[start:stop])


_PARALLEL_STEPS = 100_000  # run-steps below which a loop runs in the calling thread (~1 ms of work)


def _compiled(kernel: str, C_nb0, velocity0, position0, delta_theta_b, delta_v_b, step_s, every,
              errors: IncrementErrors | None = None, attitude: bool = True,
              reference_n: np.ndarray | None = None) -> Strapdown:
    """Run a compiled strapdown loop of :mod:`navtrade._strapdown`.

    Without ``errors``: over the leading axes of the increments (flattened to runs; the
    initial state broadcast against them). With ``errors``: increments (steps, 3) shared
    by its runs, the errors added in the loop, outputs (runs, out, ...).
    """
    from navtrade import _strapdown  # numba loads on the first propagation, not at import
    from navtrade.sensors import _imu_kernel  # not sensors.imu: it imports the configuration

    steps = np.shape(delta_theta_b)[-2]
    if errors is None:
        lead = np.shape(delta_theta_b)[:-2]
        n = int(np.prod(lead))
        error_args = _imu_kernel.no_errors(n)
    else:
        lead, n = (errors.runs,), errors.runs
        error_args = errors.kernel_args()

    def flat(x, tail):
        return np.ascontiguousarray(np.broadcast_to(x, lead + tail), dtype=float).reshape((n,) + tail)

    def increments(x):  # (steps, 3): shared by all runs
        return flat(x, (steps, 3)) if np.ndim(x) > 2 else np.ascontiguousarray(x, dtype=float).reshape(1, steps, 3)

    loop = getattr(_strapdown, kernel)
    if n * steps < _PARALLEL_STEPS:
        loop = _strapdown.SERIAL.get(kernel, loop)
    state = flat(C_nb0, (3, 3)), flat(velocity0, (3,)), flat(position0, (3,))
    # a writable copy: a read-only array (the cached truth's) is another type to numba, another compilation
    out = steps // every + 1
    reference_n = np.zeros((out, 3)) if reference_n is None else np.array(reference_n, dtype=float, order="C")
    if reference_n.shape != (out, 3):  # the loop reads it unchecked at every output sample
        raise ValueError(f"reference_n of shape {reference_n.shape}: must be ({out}, 3), one position per output sample")
    arrays = loop(*state, increments(delta_theta_b), increments(delta_v_b), error_args, float(step_s), int(every),
                  bool(attitude), reference_n)
    if not attitude:
        return Strapdown(None, None, None, arrays[3].reshape(lead + arrays[3].shape[1:]))
    return Strapdown(*(a.reshape(lead + a.shape[1:]) for a in arrays))


class Kinematic(Mechanization):
    """The paper's recursion: ``v_b[k+1] = v_b[k] + a_b h``, ``v_n = C_nb v_b``, no gravity.

    The accelerometer increments are the kinematic ``a_b h`` of the flight's phases,
    so an attitude error only misdirects the body velocity.
    Error dynamics: ``dp' = C dv_b + [v_n x] phi``, ``dv_b' = -dba``, ``phi' = C dbg``.
    """

    name = "kinematic"
    velocity_frame = "b"
    kernel = "kinematic"

    def ideal_truth(self, flight: Truth, trajectory: Trajectory) -> Truth:
        return flight

    def initial_state(self, truth: Truth):
        return truth.C_nb[0], truth.velocity0_b, truth.position_n[0]

    def propagate(self, C_nb0, velocity0, position0, delta_theta_b, delta_v_b, step_s, every=1):
        return _compiled(self.kernel, C_nb0, velocity0, position0, delta_theta_b, delta_v_b, step_s, every)

    def error_dynamics(self, truth, start, stop):
        C = self._mid_C(truth, start, stop)
        v = truth.velocity_n[start : stop + 1]
        F = np.zeros((stop - start, INS_STATES, INS_STATES))
        F[:, _POS, _VEL] = C
        F[:, _POS, _ATT] = skew(0.5 * (v[1:] + v[:-1]))
        F[:, _VEL, _BA] = -np.eye(3)
        F[:, _ATT, _BG] = C
        return F


class LocalLevel(Mechanization):
    """Flat, non-rotating Earth strapdown on specific force: ``v[k+1] = v[k] + C_mid dv_b + g h``.

    A tilt error phi couples ``g phi`` into acceleration as in a real INS.
    Error dynamics: ``dp' = dv_n``, ``dv_n' = [f_n x] phi - C dba``, ``phi' = C dbg``.
    """

    name = "local-level"
    velocity_frame = "n"
    kernel = "local_level"

    def ideal_truth(self, flight: Truth, trajectory: Trajectory) -> Truth:
        # the inverse of the velocity update (as pyins ``generate_imu`` does), so an
        # ideal IMU reproduces the flight to rounding
        h = flight.imu_step_s
        C_mid = kinematics.half_step_C(flight.C_nb, flight.delta_theta_b)
        dv_n = np.diff(flight.velocity_n, axis=0) - kinematics.GRAVITY_N_MPS2 * h
        return replace(flight, delta_v_b=np.einsum("kji,kj->ki", C_mid, dv_n), mechanization=self)

    def initial_state(self, truth: Truth):
        return truth.C_nb[0], truth.velocity_n[0], truth.position_n[0]

    def propagate(self, C_nb0, velocity0, position0, delta_theta_b, delta_v_b, step_s, every=1):
        return _compiled(self.kernel, C_nb0, velocity0, position0, delta_theta_b, delta_v_b, step_s, every)

    def error_dynamics(self, truth, start, stop):
        C = self._mid_C(truth, start, stop)
        v = truth.velocity_n[start : stop + 1]
        f_n = np.diff(v, axis=0) / truth.imu_step_s - kinematics.GRAVITY_N_MPS2
        F = np.zeros((stop - start, INS_STATES, INS_STATES))
        F[:, _POS, _VEL] = np.eye(3)
        F[:, _VEL, _ATT] = skew(f_n)
        F[:, _VEL, _BA] = -C
        F[:, _ATT, _BG] = C
        return F




def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` over the last axis (faster than ``np.cross`` on small batches)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _previous(x: np.ndarray) -> np.ndarray:
    """``x[k-1]`` along the time axis (-2), zero before the first sample."""
    out = np.zeros_like(x)
    out[..., 1:, :] = x[..., :-1, :]
    return out


class Wgs84(Mechanization):
    """Strapdown on the rotating WGS-84 ellipsoid: latitude, longitude, ellipsoidal height,
    NED velocity, attitude to the local NED frame (the equations: docs/models.md).

    Per step ``k -> k+1`` of length h, on the coning/sculling-corrected increments
    ``sigma``, ``dv'`` (:meth:`corrected_increments`), with the Earth terms of state k
    (Earth rate ``w_ie``, transport rate ``w_en``, normal gravity ``g``, radii M, N;
    :mod:`navtrade.earth`) and ``zeta = (w_ie + w_en) h``::

        v[k+1]   = v[k] + u - zeta x u / 2 + (g - (2 w_ie + w_en) x v[k]) h,   u = C[k] dv'
        lat[k+1] = lat[k] + h (v_N[k] + v_N[k+1]) / (2 (M + h_e))
        lon[k+1] = lon[k] + h (v_E[k] + v_E[k+1]) / (2 (N + h_e) cos lat)
        h_e[k+1] = h_e[k] - h (v_D[k] + v_D[k+1]) / 2
        C[k+1]   = exp(-[zeta x]) C[k] exp([sigma x])

    The Earth terms at the start of the step are first order in h; over a 0.1 s step
    they change by parts in 1e6, far below the IMU errors studied. The truth's ideal
    increments invert exactly this update (:meth:`ideal_truth`).
    """

    name = "wgs84"
    velocity_frame = "n"
    kernel = "wgs84"
    positions_n = False

    # ---------------------------------------------------------------- the update

    def corrected_increments(self, delta_theta_b, delta_v_b):
        """Coning and sculling corrections of raw increments (..., steps, 3) (rad, m/s).

        ``sigma = dtheta + dtheta_prev x dtheta / 12`` and
        ``dv' = dv + dtheta x dv / 2 + (dtheta_prev x dv + dv_prev x dtheta) / 12``
        (two-sample forms for linear rate and specific force, Savage 1998; the
        increment before the first is taken as zero).
        """
        previous_theta, previous_v = _previous(delta_theta_b), _previous(delta_v_b)
        sigma = delta_theta_b + _cross(previous_theta, delta_theta_b) / 12.0
        dv = (delta_v_b + 0.5 * _cross(delta_theta_b, delta_v_b)
              + (_cross(previous_theta, delta_v_b) + _cross(previous_v, delta_theta_b)) / 12.0)
        return sigma, dv

    @staticmethod
    def _frame_terms(position: np.ndarray, velocity_n: np.ndarray, h: float):
        """The Earth terms of one step (:func:`navtrade.earth.strapdown_step_terms`, which
        the compiled kernel shares) from a state (..., 3) (rad, rad, m) and (..., 3) (m/s).

        Returns ``S = [zeta x]`` (..., 3, 3) with ``zeta = (w_ie + w_en) h`` the rotation
        of the NED frame over the step, ``(g - (2 w_ie + w_en) x v) h`` (..., 3), m/s, and
        the position-update scales ``1/(M + h_e)``, ``1/((N + h_e) cos lat)`` (...), 1/m.
        """
        *zeta, drift_n, drift_e, drift_d, north_scale, east_scale = earth.strapdown_step_terms(
            position[..., 0], position[..., 2], *np.moveaxis(velocity_n, -1, 0), h)
        return skew(np.stack(zeta, axis=-1)), np.stack([drift_n, drift_e, drift_d], axis=-1), north_scale, east_scale

    @staticmethod
    def _frame_rotation(S: np.ndarray) -> np.ndarray:
        """``exp(-[zeta x]) = I - S + S^2 / 2`` to |zeta|^3 ~ 1e-15 (orthogonal to |zeta|^4)."""
        return np.eye(3) - S + 0.5 * (S @ S)

    def propagate(self, C_nb0, velocity0, position0, delta_theta_b, delta_v_b, step_s, every=1):
        """Integrate measured increments (..., steps, 3) from a state, their coning and sculling
        corrections (:meth:`corrected_increments`) applied in the loop (compiled:
        ``navtrade._strapdown.wgs84``)."""
        return _compiled(self.kernel, C_nb0, velocity0, position0, delta_theta_b, delta_v_b, step_s, every)

    # ---------------------------------------------------------------- the truth

    def ideal_truth(self, flight, trajectory):
        """The increments a perfect IMU measures along the flight on the rotating Earth
        (Earth and transport rate in the gyros, gravity and Coriolis in the accelerometers):
        the exact inverse of :meth:`propagate` and :meth:`corrected_increments`."""
        from scipy.spatial.transform import Rotation  # on first use: the CLI starts without scipy

        h = flight.imu_step_s
        geodetic = self._geodetic_track(flight, trajectory)
        C, v = flight.C_nb, flight.velocity_n
        S, drift, _, _ = self._frame_terms(geodetic[:-1], v[:-1], h)
        # C[k+1] = E C[k] exp([sigma x]), E = exp(-[zeta x])  ->  exp([sigma x]) = C[k]' E' C[k+1]
        body = np.swapaxes(C[:-1], -1, -2) @ np.swapaxes(self._frame_rotation(S), -1, -2) @ C[1:]
        sigma = Rotation.from_matrix(body).as_rotvec()
        # v[k+1] - v[k] - drift = (I - S / 2) u,  u = C[k] dv'
        u = np.linalg.solve(np.eye(3) - 0.5 * S, (v[1:] - v[:-1] - drift)[..., None])[..., 0]
        dv_corrected = np.einsum("kji,kj->ki", C[:-1], u)
        delta_theta_b, delta_v_b = self._uncorrected(sigma, dv_corrected)
        return replace(flight, delta_theta_b=delta_theta_b, delta_v_b=delta_v_b, mechanization=self,
                       position_geodetic=geodetic)

    def _uncorrected(self, sigma, dv_corrected):
        """Raw increments whose :meth:`corrected_increments` are the given ones (fixed point:
        the corrections are ~|dtheta| / 12 relative, so each pass gains ~3 digits)."""
        theta, dv = sigma, dv_corrected
        for _ in range(50):
            theta_next = sigma - _cross(_previous(theta), theta) / 12.0
            dv_next = dv_corrected - (0.5 * _cross(theta_next, dv)
                                      + (_cross(_previous(theta_next), dv) + _cross(_previous(dv), theta_next)) / 12.0)
            if np.array_equal(theta_next, theta) and np.array_equal(dv_next, dv):
                break
            theta, dv = theta_next, dv_next
        return theta, dv

    def _geodetic_track(self, flight, trajectory) -> np.ndarray:
        """Latitude, longitude (rad) and height (m) of the flight, (samples, 3): the INS's own
        position update on the flight's NED velocity, from the start (the NED origin
        moved by ``initial_position_m``)."""
        lat0, lon0 = np.radians(trajectory.initial_latitude_deg), np.radians(trajectory.initial_longitude_deg)
        north, east, down = trajectory.initial_position_m
        meridian, prime_vertical = earth.radii_m(lat0)
        start_lat = lat0 + north / meridian
        height = -flight.position_n[:, 2]
        mean_v = 0.5 * flight.imu_step_s * (flight.velocity_n[1:] + flight.velocity_n[:-1])
        lat = np.full(len(height), start_lat)
        for _ in range(50):  # lat[k] enters the radius of step k: fixed point, converges in a few passes
            M, _ = earth.radii_m(lat[:-1])
            lat_next = np.concatenate([[start_lat], start_lat + np.cumsum(mean_v[:, 0] / (M + height[:-1]))])
            if np.array_equal(lat_next, lat):
                break
            lat = lat_next
        _, N = earth.radii_m(lat[:-1])
        start_lon = lon0 + east / (prime_vertical * np.cos(lat0))
        lon = np.concatenate([[start_lon], start_lon + np.cumsum(mean_v[:, 1] / ((N + height[:-1]) * np.cos(lat[:-1])))])
        return np.stack([lat, lon, height], axis=-1)

    # ---------------------------------------------------------------- positions

    def initial_state(self, truth):
        return truth.C_nb[0], truth.velocity_n[0], truth.position_geodetic[0]

    def position_n(self, position, truth, samples):
        """NED metres about the truth: ``truth.position_n`` plus the geodetic difference
        in the local NED frame of the truth (radii at the truth's latitude)."""
        error = np.empty(np.broadcast_shapes(position.shape, np.shape(truth.position_n[samples])))
        error[..., 0], error[..., 1], error[..., 2] = earth.geodetic_offset_n(
            *np.moveaxis(position, -1, 0), *np.moveaxis(truth.position_geodetic[samples], -1, 0))
        return truth.position_n[samples] + error

    def correct_position(self, position, dp_n):
        out = np.empty(np.broadcast_shapes(position.shape, dp_n.shape))
        out[..., 0], out[..., 1], out[..., 2] = earth.geodetic_corrected(*np.moveaxis(position, -1, 0),
                                                                         *np.moveaxis(dp_n, -1, 0))
        return out

    # ---------------------------------------------------------------- error dynamics

    def error_dynamics(self, truth, start, stop):
        """The phi-angle error model in the truth's NED frame (derivation: docs/models.md)::

            dp_n' = dv_n + F_pp dp_n      (the NED frame moves with the truth: terms v / R)
            dv_n' = [f_n x] phi - C dba - (2 w_ie + w_en) x dv_n
                    + [v x] (2 dw_ie + dw_en) + (2 g / R) dp_D e_D
            phi'  = C dbg - w_in x phi + dw_in

        ``dw_ie``, ``dw_en`` are the rate errors that the position and velocity errors
        cause (latitude error ``dp_N / (M + h)``, height error ``-dp_D``).
        """
        h = truth.imu_step_s
        geodetic = truth.position_geodetic[start:stop]
        v_k = truth.velocity_n[start : stop + 1]
        _, drift, north_scale, east_scale = self._frame_terms(geodetic, v_k[:-1], h)
        f_n = (np.diff(v_k, axis=0) - drift) / h  # the specific force of the step, NED
        v = 0.5 * (v_k[1:] + v_k[:-1])
        lat = geodetic[:, 0]
        sin, cos, tan = np.sin(lat), np.cos(lat), np.tan(lat)
        inv_m = north_scale  # 1 / (M + h)
        inv_n = east_scale * cos  # 1 / (N + h)
        v_n, v_e, v_d = v[:, 0], v[:, 1], v[:, 2]
        w_ie = earth.earth_rate_n(lat)
        w_en = np.stack([v_e * inv_n, -v_n * inv_m, -v_e * tan * inv_n], axis=-1)
        steps = stop - start
        # rate errors per position error (columns dN, dE, dD) and per velocity error
        d_ie_dp = np.zeros((steps, 3, 3))
        d_ie_dp[:, 0, 0], d_ie_dp[:, 2, 0] = -earth.RATE_RPS * sin * inv_m, -earth.RATE_RPS * cos * inv_m
        d_en_dp = np.zeros((steps, 3, 3))
        d_en_dp[:, 2, 0] = -v_e * inv_n * inv_m / cos**2
        d_en_dp[:, 0, 2], d_en_dp[:, 1, 2], d_en_dp[:, 2, 2] = v_e * inv_n**2, -v_n * inv_m**2, -v_e * tan * inv_n**2
        d_en_dv = np.zeros((steps, 3, 3))
        d_en_dv[:, 0, 1], d_en_dv[:, 1, 0], d_en_dv[:, 2, 1] = inv_n, -inv_m, -tan * inv_n
        meridian, prime_vertical = earth.radii_m(lat)
        radius = np.sqrt(meridian * prime_vertical) + geodetic[:, 2]
        C = self._mid_C(truth, start, stop)
        F = np.zeros((steps, INS_STATES, INS_STATES))
        F[:, _POS, _VEL] = np.eye(3)
        F[:, 0, 0], F[:, 0, 2] = -v_d * inv_m, v_n * inv_m
        F[:, 1, 0], F[:, 1, 1], F[:, 1, 2] = v_e * tan * inv_m, -v_d * inv_n - v_n * tan * inv_m, v_e * inv_n
        F[:, _VEL, _POS] = skew(v) @ (2.0 * d_ie_dp + d_en_dp)
        F[:, 5, 2] += 2.0 * earth.normal_gravity_mps2(lat, geodetic[:, 2]) / radius  # the unstable vertical
        F[:, _VEL, _VEL] = skew(v) @ d_en_dv - skew(2.0 * w_ie + w_en)
        F[:, _VEL, _ATT] = skew(f_n)
        F[:, _VEL, _BA] = -C
        F[:, _ATT, _POS] = d_ie_dp + d_en_dp
        F[:, _ATT, _VEL] = d_en_dv
        F[:, _ATT, _ATT] = -skew(w_ie + w_en)
        F[:, _ATT, _BG] = C
        return F


MECHANIZATIONS: dict[str, Mechanization] = {m.name: m for m in (Kinematic(), LocalLevel(), Wgs84())}
"""Every mechanization by its ``ins.mechanization`` name: the one list."""
