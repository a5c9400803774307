"""Affine conventions shared by the matchers, the loss, the data and PnP (numpy only).

See :mod:`navtrade.scenematch` for the pixel and affine conventions.
"""

from __future__ import annotations

import numpy as np

GRID_SPACING_PX = 20  # the paper's loss: one grid point every 20 px


def norm_matrix(size: int) -> np.ndarray:
    """3x3 matrix taking pixel coordinates to ``affine_grid`` normalized ones.

    ``x_n = (2 x + 1) / size - 1`` (``align_corners=False``: pixel centres at integers).
    """
    s = 2.0 / size
    return np.array([[s, 0.0, s / 2 - 1.0], [0.0, s, s / 2 - 1.0], [0.0, 0.0, 1.0]])


def to3(A: np.ndarray) -> np.ndarray:
    """Append the ``[0, 0, 1]`` row: ``(..., 2, 3) -> (..., 3, 3)``."""
    A = np.asarray(A, dtype=np.float64)
    last = np.broadcast_to(np.array([0.0, 0.0, 1.0]), A.shape[:-2] + (1, 3))
    return np.concatenate([A, last], axis=-2)


def px_to_theta(A_px: np.ndarray, size: int) -> np.ndarray:
    """Pixel affine ``(..., 2, 3)`` -> normalized ``theta`` ``(..., 2, 3)``."""
    N = norm_matrix(size)
    return (N @ to3(A_px) @ np.linalg.inv(N))[..., :2, :]


def theta_to_px(theta: np.ndarray, size: int) -> np.ndarray:
    """Normalized ``theta`` ``(..., 2, 3)`` -> pixel affine ``(..., 2, 3)``."""
    N = norm_matrix(size)
    return (np.linalg.inv(N) @ to3(theta) @ N)[..., :2, :]


def compose(A_outer: np.ndarray, A_inner: np.ndarray) -> np.ndarray:
    """``x -> A_outer(A_inner(x))`` as one ``(2, 3)`` affine."""
    return (to3(A_outer) @ to3(A_inner))[..., :2, :]


def grid_points(size: int, spacing: int = GRID_SPACING_PX) -> np.ndarray:
    """Grid points one every ``spacing`` px, centred in a ``size`` px image; shape ``(n, 2)`` px."""
    n = (size - 1) // spacing + 1
    start = ((size - 1) - spacing * (n - 1)) / 2.0
    v = start + spacing * np.arange(n)
    xx, yy = np.meshgrid(v, v)
    return np.stack([xx.ravel(), yy.ravel()], axis=1)


def apply(A: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map points ``(n, 2)`` through a ``(2, 3)`` affine."""
    return pts @ np.asarray(A)[:, :2].T + np.asarray(A)[:, 2]


def grid_rmse_px(A_est: np.ndarray, A_true: np.ndarray, size: int, spacing: int = GRID_SPACING_PX) -> float:
    """RMS distance (px, in the reference crop) between grid points mapped by two affines."""
    g = grid_points(size, spacing)
    d = apply(A_est, g) - apply(A_true, g)
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))))
