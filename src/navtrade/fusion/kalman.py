"""Kalman filter algebra as pure functions (the equation above each line)."""

import numpy as np
from scipy.linalg import expm


def van_loan(F: np.ndarray, Qc: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Discretize ``dx/dt = F x + w``, ``E[w w'] = Qc delta(t)`` over ``dt_s``.

    Returns
    -------
    Phi : ndarray, shape (n, n), transition matrix.
    Qd : ndarray, shape (n, n), process noise covariance of the interval.
    """
    n = F.shape[0]
    # expm([[-F, Qc], [0, F']] dt) = [[., Phi^-1 Qd], [0, Phi']]  (Van Loan 1978)
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n] = -F
    block[:n, n:] = Qc
    block[n:, n:] = F.T
    M = expm(block * dt_s)
    Phi = M[n:, n:].T
    Qd = Phi @ M[:n, n:]
    return Phi, 0.5 * (Qd + Qd.T)


def predict(P: np.ndarray, Phi: np.ndarray, Qd: np.ndarray) -> np.ndarray:
    """Covariance prediction."""
    # P = Phi P Phi' + Qd
    P = Phi @ P @ Phi.T + Qd
    return 0.5 * (P + P.T)


def correct(P: np.ndarray, H: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Covariance correction in Joseph form.

    Returns
    -------
    K : ndarray, shape (n, m), gain.
    P : ndarray, shape (n, n), posterior covariance.
    S : ndarray, shape (m, m), innovation covariance.
    """
    # S = H P H' + R ;  K = P H' S^-1
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    # P = (I - K H) P (I - K H)' + K R K'
    A = np.eye(P.shape[0]) - K @ H
    P = A @ P @ A.T + K @ R @ K.T
    return K, 0.5 * (P + P.T), S
