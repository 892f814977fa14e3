"""The one power-of-two balancing of a matrix (exact in floating point), and the matrix exponential through it.

The loop's states mix metres and ampere-turns, so its matrices span ~15 decades
(Kf ~ 1e7 A/m, Pade poles ~ 1e4 rad/s). A diagonal similarity by powers of two,
``T^-1 M T`` with ``T = diag(s)``, changes no bit of the information and brings
the entries together: expm needs far fewer squarings, Lyapunov and Hamiltonian
solves keep their accuracy. Every caller balances through :func:`balance`.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.linalg.lapack

__all__ = ["balance", "balancing", "balancing_batch", "expm_balanced"]


def balancing(M: np.ndarray) -> np.ndarray:
    """The power-of-two scaling ``s`` (LAPACK gebal, no permutation) with ``diag(1/s) M diag(s)`` balanced.

    LAPACK's dgebal directly: scipy.linalg.matrix_balance(permute=False, separate=True) returns the same scaling
    with 10 us of wrapping around a 1-3 us call (the tuner balances every loop of every evaluation's scan)."""
    M = np.asarray(M, dtype=float)
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise ValueError(f"balancing needs a square matrix, not one of shape {M.shape}")
    if not np.isfinite(M).all():
        raise ValueError("array must not contain infs or NaNs")
    _, _, _, scale, info = scipy.linalg.lapack.dgebal(M, scale=1, permute=0)
    if info != 0:
        raise ValueError(f"dgebal failed (info {info})")
    return np.asarray(scale, dtype=float)


def balance(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(diag(1/s) M diag(s), s)``: the balanced matrix and its scaling (powers of two: exact both ways)."""
    s = balancing(M)
    return M * (1.0 / s)[:, None] * s[None, :], s


def expm_balanced(M: np.ndarray) -> np.ndarray:
    """expm(M) computed in balanced coordinates and mapped back exactly.

    scipy's scaling-and-squaring on the raw loop matrix took ~7 ms (many squarings)
    instead of ~0.1 ms, and lost digits to the squarings.
    """
    balanced, s = balance(M)
    return scipy.linalg.expm(balanced) * s[:, None] / s[None, :]


def balancing_batch(A: np.ndarray, iterations: int = 16) -> np.ndarray:
    """Power-of-two scalings ``s`` (M, n) with ``diag(1/s) A_i diag(s)`` balanced, for a batch A (M, n, n) at once.

    The row and column norms of every state are equalized by powers of two (the idea of LAPACK's gebal, all states
    updated together and damped to a square root per sweep): exact in floating point like :func:`balancing`, which
    it may differ from by a power of two here and there (any such scaling is an exact similarity).
    """
    A = np.abs(np.asarray(A, dtype=float))
    M, n, _ = A.shape
    off = A * (1.0 - np.eye(n))[None]
    log_s = np.zeros((M, n))
    for _ in range(iterations):
        s = np.exp2(log_s)
        scaled = off * (1.0 / s)[:, :, None] * s[:, None, :]
        rows, cols = scaled.sum(axis=2), scaled.sum(axis=1)
        ok = (rows > 0) & (cols > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(ok, np.round(0.5 * np.log2(rows / cols)), 0.0)
        if not np.any(step):
            break
        log_s += step
    return np.exp2(log_s)
