"""Flight phases -> truth states and ideal inertial measurements.

Body-rate phases (the paper's) hold a constant body rate ``omega_b`` and a constant
body-frame acceleration ``a_b`` (the paper's kinematic sense: the body-frame velocity
grows by ``a_b dt`` while the attitude turns the velocity with the body). Path phases
fly coordinated, banked turns, climbs and speed changes (:mod:`navtrade.flightpath`).
:func:`body_rate_flight` / :func:`path_flight` expand the phases into the flight
(attitude, velocity) on the IMU grid; each mechanization derives its ideal increments
from that flight. Outputs are every ``step_ratio``-th sample.
"""

from dataclasses import dataclass

import dataclasses

import numpy as np

from navtrade import _disk_cache, flightpath, kinematics, logs, recorded
from navtrade._cache import cached
from navtrade.config import Trajectory
from navtrade.mechanization import MECHANIZATIONS, Mechanization
from navtrade.units import DEG


@dataclass(frozen=True)
class Truth:
    """Truth trajectory on the IMU grid (``samples = steps + 1``).

    Attributes
    ----------
    imu_step_s : IMU sampling interval, s.
    step_ratio : IMU samples per output step.
    time_s : ndarray, shape (samples,)
    C_nb : ndarray, shape (samples, 3, 3), body-to-NED.
    position_n : ndarray, shape (samples, 3), m, NED.
    velocity_n : ndarray, shape (samples, 3), m/s, NED.
    velocity0_b : ndarray, shape (3,), m/s, initial body-frame velocity.
    delta_theta_b : ndarray, shape (steps, 3), rad, ideal gyro increments.
    delta_v_b : ndarray, shape (steps, 3), m/s, ideal accelerometer increments of
        ``mechanization``: the kinematic ``a_b h`` of the phases (``kinematic``) or
        specific-force increments (the others).
    mechanization : the mechanization whose ideal IMU these increments are.
    position_geodetic : ndarray, shape (samples, 3), latitude rad, longitude rad,
        ellipsoidal height m (``wgs84`` only, else None).
    """

    imu_step_s: float
    step_ratio: int
    time_s: np.ndarray
    C_nb: np.ndarray
    position_n: np.ndarray
    velocity_n: np.ndarray
    velocity0_b: np.ndarray
    delta_theta_b: np.ndarray
    delta_v_b: np.ndarray
    mechanization: Mechanization
    position_geodetic: np.ndarray | None = None

    @property
    def output_time_s(self) -> np.ndarray:
        return self.time_s[:: self.step_ratio]


def initial_C_nb(trajectory: Trajectory) -> np.ndarray:
    """Body-to-NED matrix at the start: [roll, pitch, yaw] in degrees (aerospace ZYX order),
    or for a path flight wings level along the initial velocity."""
    from scipy.spatial.transform import Rotation  # on first use: a truth read from the disk cache needs none

    if trajectory.is_path:
        euler, _ = flightpath.expand(trajectory.initial_velocity_mps, trajectory.phases[:1], [0], 1.0)
        return Rotation.from_euler("ZYX", euler[0]).as_matrix()
    roll, pitch, yaw = trajectory.initial_attitude_deg
    return Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True).as_matrix()


def generate(trajectory: Trajectory, rate_hz: float, mechanization: Mechanization) -> Truth:
    """Truth trajectory at ``rate_hz`` with the ideal IMU increments of ``mechanization``."""
    return mechanization.ideal_truth(kinematic_flight(trajectory, rate_hz), trajectory)


def body_rate_flight(trajectory: Trajectory, h: float, counts: list[int]):
    """Expand body-rate phases (the paper's): constant ``omega_b`` and ``a_b`` per phase.

    Returns
    -------
    C_nb : ndarray, shape (samples, 3, 3); velocity_n : ndarray, shape (samples, 3), m/s, NED;
    delta_theta_b, delta_u_b : ndarray, shape (steps, 3), rad and m/s, the body rates and
    body-frame accelerations times h.
    """
    rates = np.repeat([np.multiply(p.body_rate_dps, DEG) for p in trajectory.phases], counts, axis=0)
    accels = np.repeat([p.accel_mps2 for p in trajectory.phases], counts, axis=0)
    delta_theta_b = rates * h
    delta_u_b = accels * h
    C0 = initial_C_nb(trajectory)
    C_nb = kinematics.attitude_chain(C0, kinematics.rotation_matrices(delta_theta_b))
    velocity0_b = C0.T @ np.asarray(trajectory.initial_velocity_mps)
    velocity_n = kinematics.kinematic_velocity_n(C_nb, velocity0_b, delta_u_b)
    return C_nb, velocity_n, delta_theta_b, delta_u_b


def path_flight(trajectory: Trajectory, h: float, counts: list[int]):
    """Expand path phases (coordinated turns, climbs, speed changes; :mod:`navtrade.flightpath`).

    The attitude and velocity come from the path; the body increments are the ones that
    chain to them exactly: ``delta_theta_b[k] = log(C[k]' C[k+1])`` and
    ``delta_u_b[k] = v_b[k+1] - v_b[k]`` with ``v_b = C' v_n``. Same returns as
    :func:`body_rate_flight`.
    """
    from scipy.spatial.transform import Rotation  # on first use: a truth read from the disk cache needs none

    euler, velocity_n = flightpath.expand(trajectory.initial_velocity_mps, trajectory.phases, counts, h)
    return chained_increments(Rotation.from_euler("ZYX", euler).as_matrix(), velocity_n)


def chained_increments(C_nb: np.ndarray, velocity_n: np.ndarray):
    """``C_nb``, ``velocity_n`` and the body increments that chain to them exactly:
    ``delta_theta_b[k] = log(C[k]' C[k+1])`` (rad), ``delta_u_b[k] = v_b[k+1] - v_b[k]``
    (m/s) with ``v_b = C' v_n``; shapes (samples, 3, 3), (samples, 3), (steps, 3) twice."""
    from scipy.spatial.transform import Rotation  # on first use: a truth read from the disk cache needs none

    delta_theta_b = Rotation.from_matrix(np.swapaxes(C_nb[:-1], 1, 2) @ C_nb[1:]).as_rotvec()
    velocity_b = np.einsum("kji,kj->ki", C_nb, velocity_n)
    return C_nb, velocity_n, delta_theta_b, np.diff(velocity_b, axis=0)


def recorded_flight(trajectory: Trajectory, h: float, counts: list[int]):
    """A recorded trajectory (``trajectory.source = "path"``, :mod:`navtrade.recorded`);
    same returns as :func:`body_rate_flight`."""
    record = logs.read_trajectory(trajectory.path_file)
    C_nb, velocity_n, _ = recorded.flight(record, trajectory.path_position_sigma_m, trajectory.duration_s, h)
    return chained_increments(C_nb, velocity_n)


def kinematic_flight(trajectory: Trajectory, rate_hz: float) -> Truth:
    """The flight of the phases on the IMU grid, with the phases' own increments (body
    rates and ``a_b h``: the ``kinematic`` mechanization's ideal IMU); each mechanization
    derives its ideal increments from this flight."""
    step_ratio = round(trajectory.step_s * rate_hz)
    h = trajectory.step_s / step_ratio
    counts = [round(p.duration_s / h) for p in trajectory.phases]
    expand = recorded_flight if trajectory.source == "path" else path_flight if trajectory.is_path else body_rate_flight
    C_nb, velocity_n, delta_theta_b, delta_u_b = expand(trajectory, h, counts)
    position_n = kinematics.trapezoid_positions(np.asarray(trajectory.initial_position_m), velocity_n, h)
    return Truth(
        imu_step_s=h,
        step_ratio=step_ratio,
        time_s=np.arange(len(delta_theta_b) + 1) * h,
        C_nb=C_nb,
        position_n=position_n,
        velocity_n=velocity_n,
        # a record's start velocity is the spline's, not the first difference in the keys
        velocity0_b=C_nb[0].T @ velocity_n[0] if trajectory.source == "path"
        else initial_C_nb(trajectory).T @ np.asarray(trajectory.initial_velocity_mps),
        delta_theta_b=delta_theta_b,
        delta_v_b=delta_u_b,
        mechanization=MECHANIZATIONS["kinematic"],
    )


@cached(max_bytes=256 * 2**20)
def truth_at(trajectory: Trajectory, rate_hz: float, mechanization: str) -> Truth:
    """The cached :func:`generate` for a mechanization named in ``ins.mechanization``
    (the INS, the ESKF and lincov share one truth; the one place the name is looked up).

    Kept on disk too (:mod:`navtrade._disk_cache`), except the flight of a recorded
    trajectory (``source = "path"``): it reads a file the key does not cover."""
    def compute() -> Truth:
        return generate(trajectory, rate_hz, MECHANIZATIONS[mechanization])

    if trajectory.source == "path":
        return compute()
    inputs = [trajectory.model_dump(mode="json"), rate_hz, mechanization]
    return _from_arrays(_disk_cache.arrays("truth", inputs, lambda: _to_arrays(compute())))


def _to_arrays(truth: Truth) -> dict[str, np.ndarray]:
    fields = {f.name: getattr(truth, f.name) for f in dataclasses.fields(Truth)}
    fields["mechanization"] = truth.mechanization.name
    if fields["position_geodetic"] is None:
        del fields["position_geodetic"]
    return {name: np.asarray(value) for name, value in fields.items()}


def _from_arrays(arrays: dict[str, np.ndarray]) -> Truth:
    fields = dict(arrays)
    fields["imu_step_s"], fields["step_ratio"] = float(fields["imu_step_s"]), int(fields["step_ratio"])
    fields["mechanization"] = MECHANIZATIONS[str(fields["mechanization"])]
    return Truth(**fields)
