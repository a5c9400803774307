"""The paper's training loss: RMSE between grid points mapped by the predicted and true affine.

The grid has one point every 20 px over the real-time image (7 x 7 points at 128 px). The loss is
expressed in reference-crop pixels, so its value reads directly as a registration error.
"""

from __future__ import annotations

import torch

from navtrade.scenematch.geometry import GRID_SPACING_PX, grid_points, norm_matrix


def grid_rmse(theta_pred: torch.Tensor, theta_true: torch.Tensor, size: int,
              spacing: int = GRID_SPACING_PX, eps: float = 1e-6) -> torch.Tensor:
    """Per-pair grid RMSE in pixels.

    Parameters
    ----------
    theta_pred, theta_true : Tensor, shape (B, 2, 3)
        Normalized affines (``affine_grid`` convention, ``align_corners=False``).
    size : int
        Image side in px.
    spacing : int
        Grid spacing in px (20 in the paper).
    eps : float
        Added under the square root (px^2) so the gradient is finite at zero error.

    Returns
    -------
    Tensor, shape (B,)
        RMS distance in px between grid points mapped by the two affines.
    """
    g = torch.as_tensor(grid_points(size, spacing), dtype=theta_pred.dtype, device=theta_pred.device)
    N = norm_matrix(size)
    # normalized grid: g_n = s * g + c, with s = 2 / size (both axes)
    g_n = g * float(N[0, 0]) + float(N[0, 2])
    g_h = torch.cat([g_n, torch.ones_like(g_n[:, :1])], dim=1)  # (n, 3)
    d = torch.einsum("bij,nj->bni", theta_pred - theta_true, g_h)  # (B, n, 2) normalized
    d_px = d / float(N[0, 0])  # back to px: a normalized unit is size / 2 px
    return torch.sqrt((d_px**2).sum(-1).mean(-1) + eps)


def grid_loss(theta_pred: torch.Tensor, theta_true: torch.Tensor, size: int,
              spacing: int = GRID_SPACING_PX) -> torch.Tensor:
    """Batch mean of :func:`grid_rmse` (px): the training objective."""
    return grid_rmse(theta_pred, theta_true, size, spacing).mean()


__all__ = ["grid_rmse", "grid_loss"]
