"""PnP: known camera poses from exact correspondences; the affine -> position chain."""

import numpy as np
import pytest

pytest.importorskip("cv2", reason="scene matching needs the vision extra: pip install 'navtrade[vision]'")

from navtrade.scenematch import pnp  # noqa: E402
from navtrade.scenematch.geometry import grid_points  # noqa: E402

S = 128
ATOL_POS = 0.01  # 1 centimetre
GSD = 5.0  # m/px


def ground_points(C, R, K):
    u = grid_points(S)
    rays = (np.linalg.inv(K) @ np.c_[u, np.ones(len(u))].T).T @ R  # world directions
    s = -C[2] / rays[:, 2]
    return u, C + rays * s[:, None]


@pytest.mark.parametrize("method", ["epnp+lm", "sqpnp"])
def test_recovers_known_pose_to_centimetres(method):
    K = pnp.camera_matrix(S)
    C = np.array([12.0, -7.0, 560.0])  # m, local E, N, U
    R = pnp.nadir_rotation(0.4, np.deg2rad(1.5), np.deg2rad(-2.0))
    u, w = ground_points(C, R, K)
    assert np.abs(pnp.project(w, C, R, K) - u).max() < 1e-9  # exact correspondences
    C_est, R_est = pnp.solve_position(u, w, K, method)
    assert np.linalg.norm(C_est - C) < ATOL_POS
    assert np.allclose(R_est, R, atol=1e-6)


def similarity(deg, scale, t_px):
    a = np.deg2rad(deg)
    M = scale * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    c = np.full(2, (S - 1) / 2)
    return np.c_[M, c - M @ c + np.asarray(t_px, float)]


def test_affine_to_position_matches_the_analytic_nadir_camera():
    # a similarity (rotation, scale s, shift t) is exactly a nadir camera at height f * GSD * s
    # above the ground point under the image centre: E = t_x * GSD, N = -t_y * GSD
    A = similarity(12.0, 1.1, (3.0, -2.0))
    expected = np.array([15.0, 10.0, pnp.nadir_altitude_m(GSD, S) * 1.1])
    for method in ("epnp+lm", "sqpnp"):
        assert np.allclose(pnp.position_from_affine(A, GSD, S, method), expected, atol=ATOL_POS)


def test_plain_epnp_is_metres_off_on_flat_nadir_scenes():
    # the reason the default is SQPnP: on exact, coplanar, fronto-parallel points plain EPnP
    # misses the altitude by metres (measured 28 m here) while SQPnP is exact
    A = similarity(12.0, 1.1, (3.0, -2.0))
    expected_h = pnp.nadir_altitude_m(GSD, S) * 1.1
    h_epnp = pnp.position_from_affine(A, GSD, S, "epnp")[2]
    assert abs(h_epnp - expected_h) > 1.0
    assert pnp.DEFAULT_METHOD == "sqpnp"


def test_unknown_method_is_rejected():
    with pytest.raises(ValueError, match="unknown PnP method"):
        pnp.solve_position(np.zeros((4, 2)), np.zeros((4, 3)), pnp.camera_matrix(S), "dls")
