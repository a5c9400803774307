"""The WGS-84 Earth: ellipsoid, rotation, normal gravity and navigation-frame rates.

Every function is batched over any leading shape. Latitude ``lat`` and longitude
are in rad, ellipsoidal height in m, velocities NED in m/s. Constants are the
WGS-84 defining and derived values (NIMA TR8350.2, 3rd ed., tables 3.1 and 3.3).

:func:`radii_m`, :func:`normal_gravity_mps2` and :func:`strapdown_step_terms` are plain
arithmetic on scalars or arrays (np.sin, np.cos, np.sqrt only), so the compiled
``wgs84`` kernel (:mod:`navtrade._strapdown`) compiles these very functions with numba:
the truth generator, the ESKF's error dynamics and the kernel share one set of Earth terms.
"""

import numpy as np

SEMI_MAJOR_AXIS_M = 6378137.0
FLATTENING = 1.0 / 298.257223563
ECCENTRICITY2 = FLATTENING * (2.0 - FLATTENING)
SEMI_MINOR_AXIS_M = SEMI_MAJOR_AXIS_M * (1.0 - FLATTENING)
RATE_RPS = 7.292115e-5
"""Earth rotation rate, rad/s."""
GM_M3PS2 = 3.986004418e14
GAMMA_EQUATOR_MPS2 = 9.7803253359
GAMMA_POLE_MPS2 = 9.8321849378
_SOMIGLIANA_K = SEMI_MINOR_AXIS_M * GAMMA_POLE_MPS2 / (SEMI_MAJOR_AXIS_M * GAMMA_EQUATOR_MPS2) - 1.0
_M_RATIO = RATE_RPS**2 * SEMI_MAJOR_AXIS_M**2 * SEMI_MINOR_AXIS_M / GM_M3PS2


def radii_m(lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Meridian radius M and prime-vertical radius N of curvature, m (Groves eq. 2.105-2.106)."""
    x = 1.0 - ECCENTRICITY2 * np.sin(lat) ** 2
    prime_vertical = SEMI_MAJOR_AXIS_M / np.sqrt(x)
    return prime_vertical * (1.0 - ECCENTRICITY2) / x, prime_vertical


def normal_gravity_mps2(lat: np.ndarray, height_m: np.ndarray) -> np.ndarray:
    """Normal gravity magnitude, m/s^2, positive down (gravitation plus centrifugal).

    Somigliana on the ellipsoid, ``g0 = g_e (1 + k sin^2 lat) / sqrt(1 - e^2 sin^2 lat)``,
    with the second-order height correction of TR8350.2 eq. 4-3:
    ``g = g0 [1 - 2 (1 + f + m - 2 f sin^2 lat) h / a + 3 h^2 / a^2]``.
    """
    s2 = np.sin(lat) ** 2
    g0 = GAMMA_EQUATOR_MPS2 * (1.0 + _SOMIGLIANA_K * s2) / np.sqrt(1.0 - ECCENTRICITY2 * s2)
    a = SEMI_MAJOR_AXIS_M
    return g0 * (1.0 - 2.0 * (1.0 + FLATTENING + _M_RATIO - 2.0 * FLATTENING * s2) * height_m / a
                 + 3.0 * height_m**2 / a**2)


def strapdown_step_terms(lat, height_m, v_north, v_east, v_down, step_s):
    """The Earth terms of one ``wgs84`` strapdown step of length ``step_s`` (s) from the state
    at its start: latitude (rad), height (m), NED velocity (m/s); scalars or arrays alike.

    Returns
    -------
    zeta_n, zeta_e, zeta_d : the rotation ``zeta = (w_ie + w_en) h`` of the NED frame over
        the step, rad, NED.
    drift_n, drift_e, drift_d : ``(g_n - (2 w_ie + w_en) x v) h``, m/s, NED: gravity and
        Coriolis over the step.
    north_scale, east_scale : ``1 / (M + h_e)`` and ``1 / ((N + h_e) cos lat)``, 1/m: the
        latitude and longitude change per metre north and east.
    """
    sin, cos = np.sin(lat), np.cos(lat)
    meridian, prime_vertical = radii_m(lat)
    north_scale, east_scale = 1.0 / (meridian + height_m), 1.0 / ((prime_vertical + height_m) * cos)
    # w_ie = W (cos, 0, -sin); w_en = (v_E/(N+h), -v_N/(M+h), -v_E tan/(N+h))
    east_rate = v_east * east_scale * cos
    zeta_n = (RATE_RPS * cos + east_rate) * step_s
    zeta_e = -v_north * north_scale * step_s
    zeta_d = -(RATE_RPS + east_rate / cos) * sin * step_s
    # (2 w_ie + w_en) x v h = zeta x v + (w_ie x v) h
    drift_n = zeta_d * v_east - zeta_e * v_down - RATE_RPS * step_s * sin * v_east
    drift_e = zeta_n * v_down - zeta_d * v_north + RATE_RPS * step_s * (sin * v_north + cos * v_down)
    drift_d = (zeta_e * v_north - zeta_n * v_east
               + step_s * (normal_gravity_mps2(lat, height_m) - RATE_RPS * cos * v_east))
    return zeta_n, zeta_e, zeta_d, drift_n, drift_e, drift_d, north_scale, east_scale


def geodetic_offset_n(lat, lon, height_m, lat_t, lon_t, height_t_m):
    """The offset of geodetic position (lat, lon, height) from (lat_t, lon_t, height_t) as
    NED metres in the local frame at the latter (radii at lat_t; longitude across +-180 deg):
    north, east, down, m. Plain arithmetic on scalars or arrays (rad, m), compiled by
    :mod:`navtrade._strapdown` as well: the INS's position error about the truth."""
    meridian, prime_vertical = radii_m(lat_t)
    north = (lat - lat_t) * (meridian + height_t_m)
    delta_lon = (lon - lon_t + np.pi) % (2.0 * np.pi) - np.pi
    return north, delta_lon * (prime_vertical + height_t_m) * np.cos(lat_t), height_t_m - height_m


def geodetic_corrected(lat, lon, height_m, dp_north_m, dp_east_m, dp_down_m):
    """Latitude, longitude (rad) and height (m) of a position less a NED error dp (m), through
    the radii at the position (the ESKF's correction). Plain arithmetic, compiled as well."""
    meridian, prime_vertical = radii_m(lat)
    return (lat - dp_north_m / (meridian + height_m), lon - dp_east_m / ((prime_vertical + height_m) * np.cos(lat)),
            height_m + dp_down_m)


def earth_rate_n(lat: np.ndarray) -> np.ndarray:
    """Earth rate in NED, ``omega_ie^n = Omega (cos lat, 0, -sin lat)``, rad/s, shape (..., 3)."""
    return RATE_RPS * np.stack([np.cos(lat), np.zeros_like(lat), -np.sin(lat)], axis=-1)


def transport_rate_n(lat: np.ndarray, height_m: np.ndarray, velocity_n: np.ndarray) -> np.ndarray:
    """Transport rate ``omega_en^n = (v_E/(N+h), -v_N/(M+h), -v_E tan(lat)/(N+h))``, rad/s, (..., 3)."""
    meridian, prime_vertical = radii_m(lat)
    east = velocity_n[..., 1] / (prime_vertical + height_m)
    return np.stack([east, -velocity_n[..., 0] / (meridian + height_m), -east * np.tan(lat)], axis=-1)


def local_ned_m(lat: np.ndarray, lon: np.ndarray, height_m: np.ndarray, lat0: float, lon0: float, height0_m: float) -> np.ndarray:
    """North, east, down offsets from ``(lat0, lon0, height0_m)``, m, shape (..., 3), by the
    radii of curvature at the origin (``north = dlat (M + h0)``, ``east = dlon (N + h0) cos lat0``):
    the first-order map the ``wgs84`` truth inverts when it turns NED velocity into latitude
    and longitude, good to metres over tens of km."""
    meridian, prime_vertical = radii_m(lat0)
    east = ((lon - lon0 + np.pi) % (2.0 * np.pi) - np.pi) * (prime_vertical + height0_m) * np.cos(lat0)
    return np.stack(np.broadcast_arrays((lat - lat0) * (meridian + height0_m), east, height0_m - np.asarray(height_m)), axis=-1)
