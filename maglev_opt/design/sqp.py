"""SLSQP on several small NLPs at once, in lockstep, so that their function and gradient evaluations share one batched
call: the multistart's starts and the feasibility phase's cost what one evaluation of all of them costs in numpy,
not one each.

SciPy's SLSQP (since 1.16) is a C routine driven by reverse communication: it returns to its caller whenever it needs
the objective and constraints (mode 1) or their gradients (mode -1) at its current point. ``scipy.optimize.minimize``
answers each request at once; :func:`solve_many` collects the requests of every problem, answers them with one call of
the caller's batched evaluator, and steps each problem's SLSQP again. Each problem is exactly the SLSQP that
``minimize(method="SLSQP")`` runs (same routine, state, tolerances); only the order of the evaluations is interleaved.
Where the routine is not importable (an older SciPy), the problems are solved one after another by ``minimize``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["SQPResult", "solve_many"]

_MESSAGES = {0: "Optimization terminated successfully", 2: "More equality constraints than independent variables",
             3: "More than 3*n iterations in LSQ subproblem", 4: "Inequality constraints incompatible",
             5: "Singular matrix E in LSQ subproblem", 6: "Singular matrix C in LSQ subproblem",
             7: "Rank-deficient equality constraint subproblem HFTI", 8: "Positive directional derivative for linesearch",
             9: "Iteration limit reached"}


@dataclass
class SQPResult:
    x: np.ndarray
    fun: float
    nit: int
    status: int
    success: bool
    message: str


def _routine():
    try:
        from scipy.optimize._slsqplib import slsqp
    except ImportError:  # SciPy before 1.16 (Fortran SLSQP without reverse communication)
        return None
    return slsqp


def solve_many(x0: list[np.ndarray], bounds: list[tuple[np.ndarray, np.ndarray]], evaluate: Callable, *,
               maxiter: int = 100, ftol: float = 1e-12) -> list[SQPResult]:
    """min f_k(x) s.t. c_k(x) >= 0, lb_k <= x <= ub_k for each problem k, by SLSQP, all problems stepped together.

    ``evaluate(ks, X)`` returns, for the problems ``ks`` at the points X (one row each), a list of
    (f, grad f, c, dc/dx) tuples. Problems may have different numbers of variables and constraints.
    """
    slsqp = _routine()
    if slsqp is None:
        return [_one_by_one(x, b, k, evaluate, maxiter, ftol) for k, (x, b) in enumerate(zip(x0, bounds))]
    K = len(x0)
    xs = [np.clip(np.asarray(x, dtype=float).copy(), lb, ub) for x, (lb, ub) in zip(x0, bounds)]
    first = evaluate(list(range(K)), xs)
    states, work = [], []
    for k in range(K):
        f, g, c, J = first[k]
        n, m = len(xs[k]), len(c)
        lb, ub = (np.asarray(b, dtype=float).copy() for b in bounds[k])
        lb[~np.isfinite(lb)] = np.nan
        ub[~np.isfinite(ub)] = np.nan
        # scipy's _slsqp_py workspace formula with no equality rows (meq = 0), topped up as it is when there are no
        # inequality rows either.
        size = n * (n + 1) // 2 + 3 * m * n + 9 * m + 8 * n * n + 35 * n + 28 + (2 * n * (n + 1) if m == 0 else 0)
        states.append({"acc": ftol, "alpha": 0.0, "f0": 0.0, "gs": 0.0, "h1": 0.0, "h2": 0.0, "h3": 0.0, "h4": 0.0, "t": 0.0,
                       "t0": 0.0, "tol": 10.0 * ftol, "exact": 0, "inconsistent": 0, "reset": 0, "iter": 0, "itermax": int(maxiter),
                       "line": 0, "m": m, "meq": 0, "mode": 0, "n": n})
        C = np.zeros((max(1, m), n), dtype=np.float64, order="F")
        C[:m] = J
        d = np.zeros(max(1, m))
        d[:m] = c
        work.append({"f": float(f), "g": np.asarray(g, dtype=float).copy(), "C": C, "d": d, "lb": lb, "ub": ub,
                     "mult": np.zeros(max(1, m + 2 * n + 2)), "buffer": np.zeros(max(size, 1)),
                     "indices": np.zeros(max(m + 2 * n + 2, 1), dtype=np.int32), "bounds": bounds[k]})
    active = list(range(K))
    cache: dict = {}
    while active:
        wanted = []
        for k in active:
            w, st = work[k], states[k]
            slsqp(st, w["f"], w["g"], w["C"], w["d"], xs[k], w["mult"], w["lb"], w["ub"], w["buffer"], w["indices"])
            if abs(st["mode"]) == 1:
                wanted.append(k)
        need = [k for k in wanted if _key(k, xs[k], work[k]) not in cache]
        if need:
            points = [np.clip(xs[k], *work[k]["bounds"]) for k in need]
            for k, out in zip(need, evaluate(need, points)):
                cache[_key(k, xs[k], work[k])] = out
        for k in wanted:
            f, g, c, J = cache[_key(k, xs[k], work[k])]
            w, st = work[k], states[k]
            if st["mode"] == 1:
                w["f"] = float(f)
                w["d"][: len(c)] = c
            else:
                w["g"][:] = g
                w["C"][: len(c)] = J
        active = wanted
        if len(cache) > 8 * K:
            cache.clear()
    out = []
    for k in range(K):
        st = states[k]
        mode = int(st["mode"])
        out.append(SQPResult(np.clip(xs[k], *work[k]["bounds"]), work[k]["f"], int(st["iter"]), mode, mode == 0,
                             _MESSAGES.get(mode, f"exit mode {mode}")))
    return out


def _key(k: int, x: np.ndarray, w: dict):
    return k, np.clip(x, *w["bounds"]).tobytes()


def _one_by_one(x0, bounds, k, evaluate, maxiter, ftol) -> SQPResult:
    import scipy.optimize

    cache: dict = {}

    def get(x):
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = evaluate([k], [x])[0]
        return cache[key]

    res = scipy.optimize.minimize(lambda x: get(x)[:2], np.asarray(x0, dtype=float), jac=True, method="SLSQP",
                                  bounds=list(zip(*bounds)), options={"ftol": ftol, "maxiter": maxiter},
                                  constraints=[{"type": "ineq", "fun": lambda x: get(x)[2], "jac": lambda x: get(x)[3]}])
    return SQPResult(np.asarray(res.x, dtype=float), float(res.fun), int(res.nit), int(res.status), bool(res.success), str(res.message))
