"""Grid loss and affine conventions."""

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="scene matching needs the vision extra: pip install 'navtrade[vision]'")
cv2 = pytest.importorskip("cv2", reason="scene matching needs the vision extra: pip install 'navtrade[vision]'")

from navtrade.scenematch.geometry import grid_points, grid_rmse_px, px_to_theta, theta_to_px  # noqa: E402
from navtrade.scenematch.loss import grid_rmse  # noqa: E402

S = 128
ATOL_PX = 1e-3  # 1/1000 px: float32 round-off of normalized coordinates at 128 px


def rot_about_centre(deg: float, t=(0.0, 0.0)) -> np.ndarray:
    a = np.deg2rad(deg)
    M = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    c = np.full(2, (S - 1) / 2)
    return np.c_[M, c - M @ c + np.asarray(t)]


def th(A):
    return torch.from_numpy(px_to_theta(np.asarray(A), S)).float()


def test_grid_has_one_point_every_20px_centred():
    g = grid_points(S)
    assert len(g) == 49
    assert np.allclose(np.unique(g[:, 0]), 3.5 + 20 * np.arange(7))


def test_loss_is_zero_for_the_true_affine():
    A = rot_about_centre(7.0, (3.0, -2.0))
    assert float(grid_rmse(th(A)[None], th(A)[None], S, eps=0.0)) == 0.0
    # with the default eps (1e-6 px^2, for a finite gradient) the floor is sqrt(eps) = 1e-3 px
    assert float(grid_rmse(th(A)[None], th(A)[None], S)) == pytest.approx(1e-3, rel=1e-3)


def test_loss_equals_translation_error_and_grows_with_error():
    A = rot_about_centre(5.0)
    for d in (0.5, 2.0, 8.0):
        B = A.copy()
        B[0, 2] += d
        assert float(grid_rmse(th(B)[None], th(A)[None], S)) == pytest.approx(d, abs=ATOL_PX)
    errs = [float(grid_rmse(th(rot_about_centre(5.0 + e))[None], th(A)[None], S)) for e in (0.5, 1, 2, 4, 8)]
    assert all(b > a for a, b in zip(errs, errs[1:]))


def test_torch_and_numpy_grid_rmse_agree():
    A, B = rot_about_centre(3.0, (1, 2)), rot_about_centre(-4.0, (0, -3))
    assert float(grid_rmse(th(B)[None], th(A)[None], S)) == pytest.approx(grid_rmse_px(B, A, S), abs=ATOL_PX)


def test_theta_round_trip_and_same_warp_as_opencv():
    A = rot_about_centre(10.0, (4.0, -6.0))
    A[:, :2] *= 1.1
    assert np.allclose(theta_to_px(px_to_theta(A, S), S), A, atol=1e-12)
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.uniform(0, 1, (S, S)).astype(np.float32), (0, 0), 2.0)
    cv_w = cv2.warpAffine(img, A, (S, S), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    grid = torch.nn.functional.affine_grid(th(A)[None], [1, 1, S, S], align_corners=False)
    t_w = torch.nn.functional.grid_sample(torch.from_numpy(img)[None, None], grid, align_corners=False)[0, 0].numpy()
    inner = slice(30, 98)  # away from the borders, where the two pad differently
    # 1e-3 in intensity: bilinear weights differ only by OpenCV's fixed-point interpolation
    assert np.abs(cv_w[inner, inner] - t_w[inner, inner]).max() < 1e-2
    assert np.abs(cv_w[inner, inner] - t_w[inner, inner]).mean() < 1e-3
