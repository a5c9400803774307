"""Scenario configuration: a TOML file validated on load.

A scenario is built in layers, later layers winning: a built-in preset (``paper``
by default), the user's TOML file, an optional scene-matching evaluation
(``--sm-from``), then ``--set KEY=VALUE`` overrides with dotted keys. Every key
carries its unit in its name. Validation errors are raised as :class:`ScenarioError`
with one line naming the key, the value and what is allowed.
"""

from __future__ import annotations

import copy
import json
import math
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from navtrade import earth, flightpath, recorded, waypoints
from navtrade._files import check_input, read_input
from navtrade.choices import DEFAULT_PNP, FUSION_MODELS, LINEAR_MODELS, MATCHERS
from navtrade.errors import ScenarioError
from navtrade.logs import read_trajectory, read_waypoints
from navtrade.mechanization import MECHANIZATIONS
from navtrade.scenematch.pnp import METHODS as PNP_METHODS
from navtrade.sensors.datasheets import IMU_PRESETS, resolve_terms

__all__ = ["ScenarioError", "Scenario", "load_scenario", "parse_assignments", "validate"]

# bounds keep every result finite: magnitudes beyond them are not physical in any unit used here
Bounded = Annotated[float, Field(ge=-1e7, le=1e7)]
Vec3 = Annotated[list[Bounded], Field(min_length=3, max_length=3)]
PositiveS = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0, le=1e9)]


_UNIFORM = "(a uniform white draw per sample, the paper's rand term, not a random walk)"
RENAMED_KEYS = {
    f"imu.{prefix}{sensor}_walk_{unit}": f"imu.{prefix}{sensor}_uniform_white_{unit} {_UNIFORM}"
    for prefix in ("", "grade_unit_")
    for sensor, unit in (("gyro", "dph"), ("accel", "ug"))
}
"""Old keys refused with a pointer to their new name."""


MAP_UNSET = ("map.path is unset: sm.source = 'images' needs a GeoTIFF reference map "
             "(the paper-images preset flies over the shipped l8_paper.tif)")


def _hashable(value: Any) -> Any:
    return tuple(_hashable(v) for v in value) if isinstance(value, list) else value


_HASH_KEY = "_hash"
"""Where an instance keeps its hash, beside its fields in ``__dict__`` (not a pydantic private
attribute: those take part in equality)."""


class _Strict(BaseModel):
    """Frozen and hashable (lists hash as tuples): a sub-config is a cache key as it is.

    The hash is computed once per instance (cache lookups hash their keys on every call) and
    kept in ``__dict__``: pydantic's equality then compares the fields alone, and neither a
    copy with updates (other fields) nor a pickle (string hashes differ between processes)
    carries it.
    """

    # strict: a number is a number (no booleans, no quoted numbers), a list a list
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, strict=True)

    def __hash__(self) -> int:
        found = self.__dict__.get(_HASH_KEY)
        if found is None:
            found = hash((type(self),) + tuple(_hashable(self.__dict__[name]) for name in type(self).__pydantic_fields__))
            self.__dict__[_HASH_KEY] = found
        return found

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        state["__dict__"] = {k: v for k, v in state["__dict__"].items() if k != _HASH_KEY}
        return state

    def model_copy(self, *, update: Any = None, deep: bool = False) -> Any:
        copied = super().model_copy(update=update, deep=deep)
        copied.__dict__.pop(_HASH_KEY, None)
        return copied


MAX_STEPS = 10**7  # output (and IMU) samples of a flight; also bounds intervals in steps


def _is_multiple(value: float, step: float) -> bool:
    ratio = value / step
    if not math.isfinite(ratio) or ratio > MAX_STEPS:  # beyond it a multiple cannot be checked or run
        return False
    return abs(ratio - round(ratio)) <= 1e-9 * max(1.0, ratio) and round(ratio) >= 1


class Phase(_Strict):
    """One flight phase: either constant body rates and body-frame acceleration (the
    paper's), or a path phase (any of :data:`flightpath.PATH_KEYS` given): heading rate
    flown as a coordinated, banked turn, flight-path angle, speed rate (see
    :mod:`navtrade.flightpath`). A path phase with none of them set is written
    ``turn_rate_dps = 0``."""

    duration_s: PositiveS
    body_rate_dps: Vec3 = [0.0, 0.0, 0.0]
    accel_mps2: Vec3 = [0.0, 0.0, 0.0]
    turn_rate_dps: Annotated[float, Field(ge=-1e3, le=1e3)] | None = None
    climb_angle_deg: Annotated[float, Field(gt=-90, lt=90)] | None = None
    vertical_speed_mps: Bounded | None = None
    speed_rate_mps2: Annotated[float, Field(ge=-1e3, le=1e3)] | None = None
    roll_rate_dps: Annotated[float, Field(gt=0, le=1e3)] | None = None
    pitch_rate_dps: Annotated[float, Field(gt=0, le=1e3)] | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> "Phase":
        # judged on values, not on which keys were written: a dumped and reloaded phase is the same phase
        if flightpath.is_path_phase(self):
            moving = [k for k in ("body_rate_dps", "accel_mps2") if any(getattr(self, k))]
            if moving:
                name = moving[0]
                raise ValueError(f"{name} = {getattr(self, name)}: a path phase (turn_rate_dps, climb_angle_deg, "
                                 "vertical_speed_mps, speed_rate_mps2) takes no body rates or body acceleration")
            if self.climb_angle_deg is not None and self.vertical_speed_mps is not None:
                raise ValueError(f"climb_angle_deg = {self.climb_angle_deg}: give climb_angle_deg or "
                                 "vertical_speed_mps, not both")
        elif self.roll_rate_dps is not None or self.pitch_rate_dps is not None:
            name = "roll_rate_dps" if self.roll_rate_dps is not None else "pitch_rate_dps"
            raise ValueError(f"{name} = {getattr(self, name)}: only a path phase (turn_rate_dps, ...) "
                             "rolls or pitches at a rate; a body-rate phase sets body_rate_dps")
        return self


class _PlanKeys(_Strict):
    """The mission-plan keys of a trajectory (guidance law: :mod:`navtrade.waypoints`)."""

    waypoints: list[Annotated[list[Bounded], Field(min_length=3, max_length=4)]] | None = None
    waypoint_file: str | None = None
    cruise_speed_mps: Annotated[float, Field(gt=0, le=1e4)] = 30.0
    max_bank_deg: Annotated[float, Field(gt=0, le=flightpath.MAX_BANK_DEG)] = 30.0
    max_climb_rate_mps: Annotated[float, Field(gt=0, le=1e4)] = 5.0


class _PathKeys(_Strict):
    """The recorded-trajectory keys (:mod:`navtrade.recorded`)."""

    source: Literal["phases", "path"] = "phases"
    path_file: str | None = None
    path_position_sigma_m: Annotated[float, Field(ge=0, le=1e4)] = 0.1


def _recorded(data: dict[str, Any]) -> dict[str, Any]:
    """Trajectory data with a recorded path's phase (its span) and start (they replace any given)."""
    try:
        keys = _PathKeys.model_validate({k: v for k, v in data.items() if k in _PathKeys.model_fields})
    except ValidationError as err:
        raise ValueError(f"trajectory.{_format_error(err)}") from None
    if keys.path_file is None:
        raise ValueError("trajectory.path_file is unset: trajectory.source = 'path' needs a trajectory CSV or ULog")
    step_s = data.get("step_s", Trajectory.model_fields["step_s"].default)
    try:
        record = read_trajectory(keys.path_file)
    except ScenarioError as err:  # the file's own one-line refusal, said of its key
        raise ValueError(f"trajectory.path_file: {err}") from None
    return data | recorded.plan_keys(record, step_s)


def _planned(data: Any) -> Any:
    """Trajectory data with a plan's phases and initial state (they replace any given)."""
    if isinstance(data, dict) and data.get("source") == "path":
        return _recorded(data)
    if not isinstance(data, dict) or (data.get("waypoints") is None and data.get("waypoint_file") is None):
        return data
    names = set(_PlanKeys.model_fields)
    try:
        plan = _PlanKeys.model_validate({k: v for k, v in data.items() if k in names})
    except ValidationError as err:
        raise ValueError(f"trajectory.{_format_error(err)}") from None
    rows = plan.waypoints
    if plan.waypoint_file is not None:
        try:
            check_input(plan.waypoint_file, "trajectory.waypoint_file")  # a FIFO or /dev/zero would block
            rows = read_waypoints(plan.waypoint_file)
        except ScenarioError as err:
            raise ValueError(f"trajectory.waypoint_file: {err}") from None
    for i, row in enumerate(rows):
        if not (-90 <= row[0] <= 90 and -180 <= row[1] <= 180) or (len(row) == 4 and row[3] <= 0):
            raise ValueError(f"trajectory.waypoints.{i} = {row}: latitude in [-90, 90] deg, longitude in "
                             "[-180, 180] deg, altitude m, optional speed > 0 m/s")
    step_s = data.get("step_s", Trajectory.model_fields["step_s"].default)
    flight = waypoints.plan_flight([waypoints.Waypoint(*row) for row in rows], step_s, plan.cruise_speed_mps,
                                   plan.max_bank_deg, plan.max_climb_rate_mps)
    try:  # the phases' own checks (roll-out inside the next leg, ...), said of the plan
        flightpath.phase_starts(flight["initial_velocity_mps"], [Phase(**p) for p in flight["phases"]])
    except ValueError as err:
        raise ValueError(f"trajectory.waypoints: the plan cannot be flown under its limits ({err})") from None
    return data | flight | {"waypoints": [list(map(float, row)) for row in rows], "initial_attitude_deg": [0.0, 0.0, 0.0]}


class Trajectory(_PlanKeys, _PathKeys):
    """Truth flight: initial state (navigation frame NED) and phases.

    With ``waypoints`` (rows latitude deg, longitude deg, altitude m[, speed m/s]) or a
    ``waypoint_file`` (CSV or QGroundControl ``.plan``, which then fills ``waypoints``),
    the phases and the initial state are the plan's (:mod:`navtrade.waypoints`), under
    ``cruise_speed_mps``, ``max_bank_deg`` and ``max_climb_rate_mps``. With
    ``source = "path"`` the flight is the recorded trajectory ``path_file`` (CSV or ULog,
    :mod:`navtrade.recorded`, smoothed to ``path_position_sigma_m``): one phase of its span
    and its start (no motion of its own: the record's is flown).

    ``initial_latitude_deg`` / ``initial_longitude_deg`` place the NED origin on the
    WGS-84 ellipsoid (used by ``ins.mechanization = "wgs84"`` only);
    ``initial_position_m`` is the start's NED offset from that origin, so the start is
    at ellipsoidal height ``-initial_position_m[2]``.
    """

    step_s: PositiveS = 0.1
    initial_latitude_deg: Annotated[float, Field(ge=-90, le=90)] = 45.0
    initial_longitude_deg: Annotated[float, Field(ge=-180, le=180)] = 0.0
    initial_position_m: Vec3 = [0.0, 0.0, -1000.0]
    initial_velocity_mps: Vec3 = [50.0, 0.0, 0.0]
    initial_attitude_deg: Vec3 = [0.0, 0.0, 0.0]
    phases: Annotated[list[Phase], Field(min_length=1)]

    @model_validator(mode="before")
    @classmethod
    def _plan(cls, data: Any) -> Any:
        return _planned(data)

    @model_validator(mode="after")
    def _phases_on_grid(self) -> "Trajectory":
        for i, phase in enumerate(self.phases):
            if not _is_multiple(phase.duration_s, self.step_s):
                raise ValueError(
                    f"trajectory.phases.{i}.duration_s = {phase.duration_s}: must be a "
                    f"positive multiple of trajectory.step_s = {self.step_s} (at most {MAX_STEPS} steps)"
                )
        if self.duration_s / self.step_s > MAX_STEPS * (1 + 1e-9):
            raise ValueError(
                f"trajectory: {self.duration_s} s at step_s = {self.step_s} is more than {MAX_STEPS} samples"
            )
        kinds = [flightpath.is_path_phase(p) for p in self.phases]
        if any(kinds) and not all(kinds):
            i = kinds.index(not kinds[0])
            raise ValueError(f"trajectory.phases.{i}: every phase is a path phase (turn_rate_dps, ...) "
                             "or every phase a body-rate phase; this flight mixes them")
        if self.is_path:
            flightpath.phase_starts(self.initial_velocity_mps, self.phases)
            if self.initial_attitude_deg != [0.0, 0.0, 0.0]:
                raise ValueError(f"trajectory.initial_attitude_deg = {self.initial_attitude_deg}: a path flight "
                                 "takes its attitude from the path (wings level, pitch = flight-path angle, "
                                 "yaw = track of initial_velocity_mps); leave it [0, 0, 0]")
        return self

    @property
    def is_path(self) -> bool:
        """Whether the phases are path phases (banked turns, climbs) rather than body rates."""
        return flightpath.is_path_phase(self.phases[0])

    @property
    def duration_s(self) -> float:
        return sum(p.duration_s for p in self.phases)


class Imu(_Strict):
    """MEMS IMU errors: ``grade`` times per-grade units, datasheet terms override.

    ``*_uniform_white_*`` terms are the paper's per-sample ``rand(0,1) * w`` draw: white
    (independent per sample and axis) and uniform on [0, w), so a mean of w/2 on top of
    the bias and a variance of w^2/12 (not a random walk; they were ``*_walk_*`` before);
    ``*_arw_*`` / ``*_vrw_*`` are datasheet white-noise densities. Scale factor (ppm),
    misalignment (mrad) and the Gauss-Markov in-run bias (sigma, correlation time) have
    no per-grade unit: explicit key, else the preset, else 0. ``bias_mode`` says how
    the constant-per-run terms (turn-on bias, scale factor, misalignment) are drawn.
    """

    grade: Annotated[float, Field(ge=0, le=1e6)] = 150.0
    preset: str | None = None
    grade_unit_gyro_bias_dph: NonNegative = 0.104
    grade_unit_gyro_uniform_white_dph: NonNegative = 0.0104
    grade_unit_gyro_arw_dpsh: NonNegative = 0.0
    grade_unit_accel_bias_ug: NonNegative = 1.0
    grade_unit_accel_uniform_white_ug: NonNegative = 0.1
    grade_unit_accel_vrw_mpsph: NonNegative = 0.0
    gyro_bias_dph: NonNegative | None = None
    gyro_uniform_white_dph: NonNegative | None = None
    gyro_arw_dpsh: NonNegative | None = None
    accel_bias_ug: NonNegative | None = None
    accel_uniform_white_ug: NonNegative | None = None
    accel_vrw_mpsph: NonNegative | None = None
    gyro_scale_factor_ppm: Annotated[float, Field(ge=0, le=1e5)] | None = None
    accel_scale_factor_ppm: Annotated[float, Field(ge=0, le=1e5)] | None = None
    gyro_misalignment_mrad: Annotated[float, Field(ge=0, le=100)] | None = None
    accel_misalignment_mrad: Annotated[float, Field(ge=0, le=100)] | None = None
    gyro_bias_instability_dph: NonNegative | None = None
    gyro_bias_correlation_s: Annotated[float, Field(gt=0, le=1e9)] | None = None
    accel_bias_instability_ug: NonNegative | None = None
    accel_bias_correlation_s: Annotated[float, Field(gt=0, le=1e9)] | None = None
    rate_hz: Annotated[float, Field(gt=0, le=10000)] = 10.0
    bias_mode: Literal["fixed", "random"] = "fixed"

    @model_validator(mode="after")
    def _known_preset(self) -> "Imu":
        if self.preset is not None and self.preset not in IMU_PRESETS:
            raise ValueError(
                f"imu.preset = {self.preset!r}: must be one of {', '.join(IMU_PRESETS)}"
            )
        terms = resolve_terms(self)
        for sensor, unit in (("gyro", "dph"), ("accel", "ug")):
            sigma = getattr(terms, f"{sensor}_bias_instability_{unit}")
            if sigma and not getattr(terms, f"{sensor}_bias_correlation_s"):
                raise ValueError(
                    f"imu.{sensor}_bias_correlation_s is unset: it must be > 0 s when "
                    f"imu.{sensor}_bias_instability_{unit} = {sigma} > 0"
                )
        return self


class VisualOdometry(_Strict):
    """VO position solution every ``period_s``; its error accumulates per period.

    ``model``: ``paper`` (``error_m * U`` per period and axis, north-east whatever the
    heading) or ``distance`` (an along-track scale error ``scale_error_percent`` of the
    distance flown and a heading error that random-walks with distance,
    ``heading_drift_deg_per_sqrt_km``: the error turns with the track). Each model reads
    only its own keys (see ``sensors/visual_odometry.py``).

    ``enabled = false``: no VO epochs at all (and so no barometer update either, which is
    taken at the VO epochs): the ESKF fuses the SM fixes alone, exactly as with a VO
    period longer than the flight; ``vn+mems+sm``, the VO cascade, is refused.
    """

    enabled: bool = True
    period_s: PositiveS = 1.0
    model: Literal["paper", "distance"] = "paper"
    error_m: NonNegative = 4.4
    scale_error_percent: Annotated[float, Field(ge=0, le=100)] = 0.0
    heading_drift_deg_per_sqrt_km: Annotated[float, Field(ge=0, le=1e3)] = 0.0


class Baro(_Strict):
    noise_m: NonNegative = 1.0


class SceneMatching(_Strict):
    """Absolute horizontal fixes every ``interval_s`` (the paper's T_sm).

    ``accuracy_m`` is the full width a of the uniform error per axis (the paper's
    accuracy): the error is uniform on [-a/2, a/2), sigma = a / sqrt(12).

    ``phase``: ``aligned`` puts the fixes at k * interval_s (the paper); ``random``
    draws the first fix per run uniformly in (0, interval_s], so averages do not
    depend on where the fixes fall relative to the turns.
    """

    interval_s: PositiveS = 100.0
    accuracy_m: Annotated[NonNegative, Field(description="uniform full width a, m (sigma = a / sqrt 12)")] = 50.0
    distribution: Literal["uniform", "gaussian"] = "uniform"
    outlier_probability: Annotated[float, Field(ge=0, le=1)] = 0.0
    outlier_error_m: NonNegative = 500.0
    phase: Literal["aligned", "random"] = "aligned"
    source: Literal["model", "images"] = "model"
    search_sigma: Annotated[float, Field(gt=0, le=100)] = 3.0
    matcher: Literal[MATCHERS] = "sift"
    pnp: Literal[PNP_METHODS] = DEFAULT_PNP


class Camera(_Strict):
    """The SM camera (``sm.source = "images"``): a square pinhole, mounted on the body.

    ``tilt_deg`` pitches the optical axis forward from nadir (0 = nadir; image up is
    the body's forward axis); the camera sits at the body origin. The appearance terms
    make each rendered view differ from the archived map as a real camera's does, drawn
    per run and epoch as the ``sm eval`` pairs are (``scenematch.data.radiometric``):
    gain uniform in ``1 +- gain_range``, bias in ``+- bias_range``, gamma in
    ``1 +- gamma_range``, a Gaussian blur of std uniform up to ``blur_sigma_px`` and white
    noise of std uniform up to ``noise_sigma`` (intensities in [0, 1]).
    """

    resolution_px: Annotated[int, Field(ge=32, le=2048)] = 128
    fov_deg: Annotated[float, Field(gt=0, lt=180)] = 60.0
    tilt_deg: Annotated[float, Field(ge=0, lt=90)] = 0.0
    gain_range: Annotated[float, Field(ge=0, lt=1)] = 0.2
    bias_range: Annotated[float, Field(ge=0, le=1)] = 0.05
    gamma_range: Annotated[float, Field(ge=0, lt=1)] = 0.2
    blur_sigma_px: Annotated[float, Field(ge=0, le=10)] = 1.0
    noise_sigma: Annotated[float, Field(ge=0, le=1)] = 0.02

    @model_validator(mode="after")
    def _ground_in_view(self) -> "Camera":
        if self.tilt_deg + self.fov_deg / 2 >= 85.0:
            raise ValueError(
                f"camera.tilt_deg + camera.fov_deg / 2 = {self.tilt_deg + self.fov_deg / 2}: must be "
                "< 85 deg (the whole view on the ground, below the horizon)"
            )
        return self


BandSpec = Annotated[int, Field(ge=1, le=64)] | Annotated[list[Annotated[int, Field(ge=1, le=64)]], Field(min_length=1, max_length=8)]


class Map(_Strict):
    """The GeoTIFF reference map (``sm.source = "images"``), read with rasterio.

    ``band`` is the reference's band (1-based, as rasterio counts) or a list of bands
    averaged; ``image_band`` is what the camera sees (another band: the appearance
    change), by default ``band``. ``origin_e_m`` / ``origin_n_m`` place the NED origin
    in the map's CRS (easting, northing, m; unset: the map's centre); the ground is
    flat at NED down ``ground_down_m``.
    """

    path: str | None = None
    band: BandSpec = 1
    image_band: BandSpec | None = None
    origin_e_m: Bounded | None = None
    origin_n_m: Bounded | None = None
    ground_down_m: Bounded = 0.0


# Filter tuning bounds: over the whole range every filter's covariance stays symmetric
# positive definite in float64 (tests/unit/test_priors.py runs each filter at the bounds);
# beyond them a prior of 1e8 m/s already loses positive definiteness to rounding.
PSD_BOUNDS = (1e-8, 1e6)
POSITION_SIGMA_BOUNDS_M = (1e-3, 1e5)
VELOCITY_SIGMA_BOUNDS_MPS = (1e-4, 1e3)
GATE_SIGMA_BOUNDS = (1.0, 1e3)


Psd = Annotated[float, Field(ge=PSD_BOUNDS[0], le=PSD_BOUNDS[1])]
PositionSigmaM = Annotated[float, Field(ge=POSITION_SIGMA_BOUNDS_M[0], le=POSITION_SIGMA_BOUNDS_M[1])]
VelocitySigmaMps = Annotated[float, Field(ge=VELOCITY_SIGMA_BOUNDS_MPS[0], le=VELOCITY_SIGMA_BOUNDS_MPS[1])]
GateSigma = Annotated[float, Field(ge=GATE_SIGMA_BOUNDS[0], le=GATE_SIGMA_BOUNDS[1])]


class Fusion(_Strict):
    """Fusion model and the filters' tuning (noise densities, priors, gate), each bounded."""

    model: Literal[FUSION_MODELS] = "vn+mems+sm"
    mems_sm_accel_psd_m2ps3: Psd = 1e-2
    vo_filter_accel_psd_m2ps3: Psd = 1.0
    sm_filter_position_psd_m2ps: Psd = 1e4
    initial_position_sigma_m: PositionSigmaM = 1.0
    initial_velocity_sigma_mps: VelocitySigmaMps = 0.1
    sm_gate_sigma: GateSigma | None = None


class Ins(_Strict):
    """The strapdown mechanization, one of :data:`navtrade.mechanization.MECHANIZATIONS`."""

    mechanization: Literal[tuple(MECHANIZATIONS)] = "kinematic"


class MonteCarlo(_Strict):
    runs: Annotated[int, Field(ge=1, le=10_000_000)] = 30
    seed: Annotated[int, Field(ge=0, lt=2**63)] = 2024  # stored as an int64 attribute


POLE_MARGIN_DEG = 1.0
"""A ``wgs84`` flight stays this far from a pole: its NED frame is singular there."""
_SHORTEST_RADIUS_M = float(earth.radii_m(0.0)[0])  # the meridian radius at the equator, the smallest


def _away_from_the_poles(trajectory: Trajectory) -> None:
    """Refuse a flight that could come within ``POLE_MARGIN_DEG`` of a pole, judged by the
    distance it can cover (speed bound by the phases' accelerations, times duration)."""
    speed = math.hypot(*trajectory.initial_velocity_mps)
    reach = math.hypot(*trajectory.initial_position_m[:2])
    for phase in trajectory.phases:
        speed += (math.hypot(*phase.accel_mps2) + abs(phase.speed_rate_mps2 or 0.0)) * phase.duration_s
        reach += speed * phase.duration_s
    lat = trajectory.initial_latitude_deg
    closest = 90.0 - abs(lat) - math.degrees(reach / _SHORTEST_RADIUS_M)
    if closest < POLE_MARGIN_DEG:
        reaches = "reach or cross a pole" if closest <= 0.0 else f"come within {closest:.2f} deg of a pole"
        raise ValueError(
            f"trajectory.initial_latitude_deg = {lat}: a flight of up to {reach / 1e3:.0f} km from there may "
            f"{reaches}; ins.mechanization = 'wgs84' needs "
            f"{POLE_MARGIN_DEG} deg (its NED frame is singular at the poles)"
        )


class Scenario(_Strict):
    """A complete, validated scenario."""

    name: str = "custom"
    trajectory: Trajectory
    imu: Imu = Imu()
    vo: VisualOdometry = VisualOdometry()
    baro: Baro = Baro()
    sm: SceneMatching = SceneMatching()
    camera: Camera = Camera()
    map: Map = Map()
    fusion: Fusion = Fusion()
    ins: Ins = Ins()
    montecarlo: MonteCarlo = MonteCarlo()

    @model_validator(mode="after")
    def _intervals_on_grid(self) -> "Scenario":
        step = self.trajectory.step_s
        checks = {"sm.interval_s": self.sm.interval_s, "vo.period_s": self.vo.period_s}
        for key, value in checks.items():
            if not _is_multiple(value, step):
                raise ValueError(
                    f"{key} = {value}: must be a positive multiple of trajectory.step_s = {step} "
                    f"(at most {MAX_STEPS} steps)"
                )
        if self.sm.source == "images" and not self.map.path:
            raise ValueError(MAP_UNSET)
        if self.sm.source == "images" and self.sm.phase != "aligned":
            raise ValueError("sm.phase = 'random': sm.source = 'images' supports aligned fixes only")
        samples = self.imu.rate_hz * step
        if abs(samples - round(samples)) > 1e-9 * samples or round(samples) < 1 or (
            self.imu.rate_hz * self.trajectory.duration_s > MAX_STEPS * (1 + 1e-9)
        ):
            raise ValueError(
                f"imu.rate_hz = {self.imu.rate_hz}: rate_hz * trajectory.step_s must be a "
                f"whole number >= 1 (step {step} s) and the flight at most {MAX_STEPS} IMU samples"
            )
        if not self.vo.enabled and self.fusion.model == "vn+mems+sm":
            raise ValueError("vo.enabled = false: fusion.model = 'vn+mems+sm' is the VO cascade (its first filter "
                             "fuses VO); without VO use 'mems+sm' or 'eskf'")
        if self.fusion.model == "eskf" and self.sm.phase != "aligned":
            raise ValueError(f"sm.phase = {self.sm.phase!r}: the eskf model supports aligned fixes only")
        if self.ins.mechanization == "wgs84":
            _away_from_the_poles(self.trajectory)
        return self

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json")

    def with_overrides(self, overrides: dict[str, Any]) -> "Scenario":
        """A new scenario with dotted-key overrides applied and validated."""
        data = self.to_dict()
        for key, value in overrides.items():
            _set_dotted(data, key, value)
        new = validate(data)
        # the sections the overrides left equal stay the same objects, so the caches keyed on
        # them match by identity, not by a field-by-field comparison at every lookup
        kept = {name: old for name in type(self).__pydantic_fields__ if (old := getattr(self, name)) == getattr(new, name)}
        return new.model_copy(update=kept)


def available_presets() -> list[str]:
    folder = resources.files("navtrade") / "presets"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def _preset_dict(name: str) -> dict[str, Any]:
    path = resources.files("navtrade") / "presets" / f"{name}.toml"
    if not path.is_file():
        raise ScenarioError(f"--preset = {name!r}: must be one of {', '.join(available_presets())}")
    return tomllib.loads(path.read_text())


def _deep_merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    if not key or any(not p for p in parts):
        raise ScenarioError(f"--set {key!r}: a key is dotted names like sm.interval_s")
    node: Any = data
    for i, part in enumerate(parts[:-1]):
        node = _child(node, part, ".".join(parts[: i + 1]))
    last = parts[-1]
    if isinstance(node, list):
        index = _list_index(node, last, key)
        node[index] = value
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise ScenarioError(f"--set {key}: {'.'.join(parts[:-1])} is a value, not a table")


def _child(node: Any, part: str, path: str) -> Any:
    if isinstance(node, list):
        return node[_list_index(node, part, path)]
    if not isinstance(node, dict):
        raise ScenarioError(f"--set {path}: the parent is a value, not a table")
    if part not in node:
        node[part] = {}
    return node[part]


def _list_index(node: list, part: str, path: str) -> int:
    if not (part.isascii() and part.isdigit()) or int(part) >= len(node):
        raise ScenarioError(f"{path}: list index must be 0..{len(node) - 1}, got {part!r}")
    return int(part)


def parse_value(text: str) -> Any:
    """A ``--set`` value: a TOML value (number, bool, list, quoted string) or a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError):
        return text


def require_utf8(text: str, option: str) -> None:
    """Command-line text must be UTF-8 (undecodable bytes arrive as lone surrogates)."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise ScenarioError(f"{option} {text!r}: not valid UTF-8 text") from None


def parse_assignments(items: list[str] | None) -> dict[str, Any]:
    """``["sm.interval_s=50", "imu.grade=[1,2]"]`` -> ``{"sm.interval_s": 50, ...}``."""
    out: dict[str, Any] = {}
    for item in items or []:
        require_utf8(item, "--set")
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ScenarioError(f"--set {item!r}: expected KEY=VALUE, e.g. sm.interval_s=50")
        if key.strip() in out:  # the last would silently win, the first go unchecked
            raise ScenarioError(f"--set {key.strip()}: given twice; give each key once")
        out[key.strip()] = parse_value(value.strip())
        _check_nesting(out[key.strip()], f"--set {key.strip()}")
    return out


def _format_error(err: ValidationError) -> str:
    first = err.errors()[0]
    # a key with a line break or another control character is shown quoted: the error stays one line
    loc = ".".join(p if isinstance(p, str) and p.isprintable() else str(p) if isinstance(p, int) else repr(p)
                   for p in first["loc"])
    message = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden" and loc in RENAMED_KEYS:
        return f"{loc}: renamed to {RENAMED_KEYS[loc]}"
    if first["type"] == "extra_forbidden":
        return f"{loc}: unknown key (see README, 'Scenario keys')"
    if first["type"] == "missing":
        return f"{loc}: required key is missing"
    if not loc:
        return message
    if first["type"] == "value_error" and isinstance(first.get("input"), dict):
        # a table's own validator: its message names the key, in full or within the table
        return message if message.startswith(loc) else f"{loc}.{message}"
    value = first.get("input")
    if first["type"] in ("float_type", "int_type") and isinstance(value, (bool, str)):
        kind = "a boolean" if isinstance(value, bool) else "a string (write numbers unquoted)"
        message = f"must be {'an integer' if first['type'] == 'int_type' else 'a number'}, not {kind}"
    return f"{loc} = {value!r}: {message}"


def validate(data: dict[str, Any]) -> Scenario:
    """Validate a scenario dictionary; raise :class:`ScenarioError` with one line."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(_format_error(err)) from None


MAX_NESTING = 16  # tables and lists: a scenario needs 4 levels, an eval.json 2


def _check_nesting(data: Any, what: str) -> None:
    """Refuse data nested deeper than :data:`MAX_NESTING` (iteratively: no RecursionError)."""
    stack = [(data, 0)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_NESTING:
            raise ScenarioError(f"{what}: nested more than {MAX_NESTING} levels deep")
        children = node.values() if isinstance(node, dict) else node if isinstance(node, list) else ()
        stack.extend((child, depth + 1) for child in children)


def _json_reject_constant(name: str) -> None:
    raise ValueError(f"{name} is not a JSON number")


def read_json(path: str | Path, what: str) -> Any:
    """A JSON document from a regular, size-limited file (NaN/Infinity refused), nesting bounded."""
    raw = read_input(path, what)
    try:
        data = json.loads(raw.decode("utf-8"), parse_constant=_json_reject_constant)
    except UnicodeDecodeError as err:
        raise ScenarioError(f"{what} {path}: not UTF-8 text ({err.reason} at byte {err.start})") from None
    except RecursionError:
        raise ScenarioError(f"{what} {path}: nested more than {MAX_NESTING} levels deep") from None
    except ValueError as err:
        raise ScenarioError(f"{what} {path}: invalid JSON ({err})") from None
    _check_nesting(data, f"{what} {path}")
    return data


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """A TOML document from a regular, size-limited file, nesting bounded."""
    raw = read_input(path, what)
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise ScenarioError(f"{what} {path}: not UTF-8 text ({err.reason} at byte {err.start})") from None
    except RecursionError:
        raise ScenarioError(f"{what} {path}: nested more than {MAX_NESTING} levels deep") from None
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{what} {path}: invalid TOML ({err})") from None
    _check_nesting(data, f"{what} {path}")
    return data


class SmEvalModel(BaseModel):
    """The ``sm_model`` object of an ``sm eval`` eval.json, validated like a scenario."""

    model_config = ConfigDict(extra="ignore", allow_inf_nan=False, strict=True)

    accuracy_m: Annotated[float, Field(ge=0, le=1e9)]
    latency_s: Annotated[float, Field(ge=0, le=1e7)]
    outlier_probability: Annotated[float, Field(ge=0, le=1)]
    distribution: Literal["uniform", "gaussian"] = "gaussian"


def read_sm_eval(path: str | Path) -> SmEvalModel:
    """The validated ``sm_model`` of an ``sm eval`` ``eval.json`` (or of its folder)."""
    path = Path(path)
    if path.is_dir():
        path = path / "eval.json"
    data = read_json(path, "--sm-from")
    if not isinstance(data, dict) or not isinstance(data.get("sm_model"), dict):
        raise ScenarioError(f"--sm-from {path}: not an sm eval.json (no 'sm_model' object)")
    try:
        return SmEvalModel.model_validate(data["sm_model"])
    except ValidationError as err:
        raise ScenarioError(f"--sm-from {path}: sm_model.{_format_error(err)}") from None


def sm_overrides_from_eval(path: str | Path, step_s: float) -> dict[str, Any]:
    """SM model keys from a ``navtrade sm eval`` ``eval.json``.

    The interval is the matcher's latency rounded up to the simulation step: a fix
    cannot come faster than it is computed. Values must be JSON numbers (not strings
    or booleans), finite and in range: ``0 <= accuracy_m``, ``0 <= latency_s``,
    ``0 <= outlier_probability <= 1``.
    """
    model = read_sm_eval(path)
    interval_s = max(1, math.ceil(model.latency_s / step_s - 1e-9)) * step_s
    return {
        "sm.accuracy_m": model.accuracy_m,
        "sm.outlier_probability": model.outlier_probability,
        "sm.interval_s": round(interval_s, 9),
        "sm.distribution": model.distribution,
    }


TRAJECTORY_FILE_KEYS = ("waypoint_file", "path_file")
"""Trajectory keys naming a file; a relative path in a scenario file is relative to that file."""


def _files_beside(user: dict[str, Any], folder: Path) -> None:
    table = user.get("trajectory")
    for key in TRAJECTORY_FILE_KEYS:
        if isinstance(table, dict) and isinstance(table.get(key), str) and not Path(table[key]).is_absolute():
            table[key] = str(folder / table[key])


def load_scenario(
    path: str | Path | None = None,
    preset: str = "paper",
    overrides: dict[str, Any] | None = None,
    sm_from: str | Path | None = None,
) -> Scenario:
    """Load and validate a scenario: preset, then file, then ``sm_from``, then overrides.

    Parameters
    ----------
    path : path to a TOML scenario, optional. Its tables are merged over the preset, and
        the result must be a valid scenario before the later layers apply.
    preset : name of a built-in preset (``paper``, ``physical``).
    overrides : dotted keys to values, e.g. ``{"sm.interval_s": 50}``.
    sm_from : a ``navtrade sm eval`` output (``eval.json`` or its folder).
    """
    data = _preset_dict(preset)
    if path is not None:
        user = read_toml(path, "scenario file")
        _files_beside(user, Path(path).parent)
        data = _deep_merge(data, {"name": Path(path).stem} | user)
        # the file must be a valid scenario on its own: a `runs = true` overridden by
        # --runs is still a bad file, and is refused rather than silently ignored
        step = validate(data).trajectory.step_s
    else:
        step = None
    layered: dict[str, Any] = {}
    if sm_from is not None:
        step = step if step is not None else validate(data).trajectory.step_s
        layered.update(sm_overrides_from_eval(sm_from, step))
    layered.update(overrides or {})
    for key, value in layered.items():
        _set_dotted(data, key, value)
    return validate(data)


REPLAY_IMU_DEFAULT = {"preset": "consumer-mems", "gyro_arw_dpsh": 5.2, "accel_vrw_mpsph": 2.1,
                      "gyro_bias_dph": 1800.0, "accel_bias_ug": 10_000.0}
"""The filter's IMU model for ``navtrade replay`` without ``--imu``: the consumer-MEMS
preset's in-run terms; the white noise of PX4 EKF2's default tuning (``EKF2_GYR_NOISE`` =
0.015 rad/s and ``EKF2_ACC_NOISE`` = 0.35 m/s^2 per 10 ms prediction step: 5.2 deg/sqrt(h)
and 2.1 m/s/sqrt(h), six and twenty times the datasheet's, for vibration and the motion
the strapdown does not model); the turn-on residuals a flight controller's MEMS keeps
after PX4's calibration (0.5 deg/s and 10 mg: BMI088 / ICM-20689 sheets give +-1 deg/s
and +-40 mg uncalibrated; the tests' CubeOrange log shows 0.26 deg/s)."""


class Replay(_Strict):
    """Options of ``navtrade replay`` (:mod:`navtrade.replay`), validated like a scenario.

    ``gnss_denied_from_s``: time (s from the log's start timestamp) from which GNSS fixes
    are no longer used, None for never. ``sm_interval_s`` and ``sm_accuracy_m``: scene-
    matching fixes after the denial, simulated from the GNSS reference (``sm.accuracy_m``'s
    meaning: uniform full width, sigma = a / sqrt 12); both or neither, and only with a
    denial; at least 0.1 s apart (the replay's output step; no matcher is faster).
    ``imu``: the filter's IMU noise model (``[imu]`` keys).
    """

    gnss_denied_from_s: NonNegative | None = None
    sm_interval_s: Annotated[float, Field(ge=0.1, le=1e6)] | None = None
    sm_accuracy_m: NonNegative | None = None
    seed: Annotated[int, Field(ge=0, lt=2**63)] = 2024
    imu: Imu = Imu(**REPLAY_IMU_DEFAULT)

    @model_validator(mode="after")
    def _sm_together(self) -> "Replay":
        if (self.sm_interval_s is None) != (self.sm_accuracy_m is None):
            given = "sm_interval_s" if self.sm_accuracy_m is None else "sm_accuracy_m"
            raise ValueError(f"{given} is set alone: scene-matching fixes need both sm_interval_s and sm_accuracy_m")
        if self.sm_interval_s is not None and self.gnss_denied_from_s is None:
            raise ValueError("sm_interval_s is set without gnss_denied_from_s: scene-matching fixes replace GNSS after a denial")
        return self


REPLAY_OPTIONS = {"gnss_denied_from_s": "--gnss-denied-from", "sm_interval_s": "--sm-interval-s",
                  "sm_accuracy_m": "--sm-accuracy-m", "seed": "--seed"}
"""The command-line option of each :class:`Replay` field (error messages name the option)."""


def replay_options(imu_file: str | Path | None = None, **options: Any) -> Replay:
    """Validated :class:`Replay` options (``None`` values left at their defaults); ``imu_file``:
    a scenario TOML whose ``[imu]`` table is the filter's IMU model. ScenarioError, one line
    naming the command-line option (``--gnss-denied-from = -1: ...``)."""
    data: dict[str, Any] = {k: v for k, v in options.items() if v is not None}
    if imu_file is not None:
        table = read_toml(imu_file, "--imu")
        if not isinstance(table.get("imu"), dict):
            raise ScenarioError(f"--imu {imu_file}: no [imu] table (write one with `navtrade imu characterize`)")
        data["imu"] = table["imu"]
    try:
        return Replay.model_validate(data)
    except ValidationError as err:
        message = _format_error(err)
        if message.startswith("imu."):
            message = f"--imu {imu_file}: {message}"
        for field, option in REPLAY_OPTIONS.items():
            message = re.sub(rf"\b{field}\b", option, message)
        raise ScenarioError(message) from None
