"""What makes a solve an optimum: the KKT residuals at the returned point, computed from the rows' exact gradients,
not the solver's word for its own convergence.

The rows and variable bounds within ``ACTIVE`` (normalized rows, 0 on their bound) of a bound are the active set and
the multipliers are the sign-constrained least-squares solution of grad f = J_A^T mu (NNLS); complementarity then
holds by construction and is not reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ACTIVE", "KKT_TOLERANCE", "KKTResiduals", "kkt_residuals"]

#: A row (normalized to 1 on its bound) or variable within this of a bound is active at the point.
ACTIVE = 1e-6
#: Stationarity (relative to |grad f|) and complementarity residuals an optimum must meet.
KKT_TOLERANCE = 1e-5


@dataclass(frozen=True)
class KKTResiduals:
    """First-order optimality of one NLP point; ``ok`` when every residual is within :data:`KKT_TOLERANCE`.

    ``stationarity``: |grad f + J^T lam + lam_x| (inf-norm) over |grad f|, with the solver's multipliers or the
    NNLS multipliers of the active set. ``complementarity``: the solver's multipliers times their rows' distance to the bound they
    push on (max), None without solver multipliers. ``primal``: the largest normalized row violation of the
    NLP at the point (the independent check judges the limits themselves). ``active_rows``: how many rows and
    variable bounds are active.
    """

    stationarity: float
    complementarity: float | None
    primal: float
    active_rows: int

    @property
    def ok(self) -> bool:
        return (math.isfinite(self.stationarity) and self.stationarity <= KKT_TOLERANCE and self.primal <= ACTIVE
                and (self.complementarity is None or self.complementarity <= KKT_TOLERANCE))

    def to_dict(self) -> dict:
        return {"stationarity": self.stationarity, "complementarity": self.complementarity, "primal": self.primal,
                "active_rows": self.active_rows, "tolerance": KKT_TOLERANCE, "ok": self.ok}


def kkt_residuals(grad: np.ndarray, c: np.ndarray, J: np.ndarray, x: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> KKTResiduals:
    """First-order optimality at x of min f s.t. c(x) >= 0, lb <= x <= ub: the rows and bounds within ACTIVE of their
    bound are the active set, and its multipliers the sign-constrained least-squares solution of
    grad f = J_A^T mu + nu (NNLS), so complementarity holds by construction and is not reported; stationarity is the
    residual over |grad f|, ``primal`` the largest row violation."""
    import scipy.optimize

    n = len(x)
    grad = np.asarray(grad, dtype=float)[:n]
    active = c <= ACTIVE
    on_lower = np.abs(x - lb) <= ACTIVE * np.maximum(1.0, np.abs(lb))
    on_upper = np.abs(x - ub) <= ACTIVE * np.maximum(1.0, np.abs(ub))
    A = np.vstack([J[active], np.eye(n)[on_lower], -np.eye(n)[on_upper]])  # normals of x - lb >= 0, ub - x >= 0
    primal = float(max(0.0, -np.min(c))) if len(c) else 0.0
    norm = max(float(np.max(np.abs(grad))), 1e-300)
    if A.shape[0]:
        mu, _ = scipy.optimize.nnls(A.T, grad)
        residual = grad - A.T @ mu
    else:
        residual = grad
    return KKTResiduals(float(np.max(np.abs(residual))) / norm, None, primal, int(A.shape[0]))
