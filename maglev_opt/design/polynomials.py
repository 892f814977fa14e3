"""Characteristic polynomials and Routh tests written in CasADi SX, for smooth stability and |S| rows."""

from __future__ import annotations

import casadi as ca


def characteristic_coefficients(A, scale: float = 1.0):
    """Coefficients [1, c_{n-1}, ..., c_0] of det(s I - A/scale) by Faddeev-LeVerrier (no eigenvalues, so smooth).

    Scaling s by a typical frequency keeps the coefficients near 1 instead of spanning 1e0..1e20.
    """
    n = A.shape[0]
    As = A / scale
    coeffs = [ca.SX(1)]
    M = ca.SX.zeros(n, n)
    I = ca.SX.eye(n)
    for k in range(1, n + 1):
        M = ca.mtimes(As, M) + coeffs[-1] * I
        coeffs.append(-ca.trace(ca.mtimes(As, M)) / k)
    return coeffs


def polynomial_at_jw(coeffs, w: float):
    """(Re p(jw), Im p(jw)) for real coefficients, highest power first."""
    n = len(coeffs) - 1
    re, im = ca.SX(0), ca.SX(0)
    for k, c in enumerate(coeffs):
        power = n - k
        term = c * w**power
        phase = power % 4  # j^power cycles 1, j, -1, -j
        if phase == 0:
            re += term
        elif phase == 1:
            im += term
        elif phase == 2:
            re -= term
        else:
            im -= term
    return re, im


def routh_first_column(coeffs):
    """First column of the Routh array; all entries > 0 iff every root has negative real part."""
    n = len(coeffs) - 1
    row0 = [coeffs[k] for k in range(0, n + 1, 2)]
    row1 = [coeffs[k] for k in range(1, n + 1, 2)]
    column = [row0[0], row1[0]] if row1 else [row0[0]]
    rows = [row0, row1]
    for _ in range(n - 1):
        upper, lower = rows[-2], rows[-1]
        new = []
        for k in range(len(upper) - 1):
            b = lower[k + 1] if k + 1 < len(lower) else ca.SX(0)
            new.append((lower[0] * upper[k + 1] - upper[0] * b) / lower[0])
        if not new:
            break
        rows.append(new)
        column.append(new[0])
    return column
