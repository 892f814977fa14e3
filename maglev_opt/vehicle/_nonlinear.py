"""A design on the nonlinear magnet F = K I^2 / z^2 with a saturating control coil (stiff solve_ivp, crash as an event, bounded cost).

The controller is the one loop description evaluated on a unit mass with no
magnet (see :mod:`._coupled`), so coil lag, sensor filter and delay carry over.
The load is the magnet's nominal force F0, so the model linearizes exactly to
the problem's (m, Kz, KIc) at (z0, I0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..analysis.responses import Scenario
from ..model.closed_loop import OUTPUT_NAMES, LoopStructure, closed_loop_function
from ..model.magnet import CONTACT, OperatingPoint, force_gap, magnet_force  # noqa: F401 - CONTACT re-exported
from ._integrate import integrate, linear_segments

OUT = {name: i for i, name in enumerate(OUTPUT_NAMES)}
NONLINEAR_UNITS = {"min_gap": "m", "min_gap_time": "s", "peak_coil_current": "A", "peak_gap_error": "m",
                   "final_gap_error": "m", "end_time": "s", "nominal_gap": "m", "coil_limit": "A"}


def controller_matrices(structure: LoopStructure, gains, loop) -> tuple[np.ndarray, ...]:
    """(A, B, C, D) of the controller: states (x, v, controller...), inputs (a, g), outputs as the closed loop."""
    return tuple(np.array(M, dtype=float) for M in closed_loop_function(structure)(gains, [1.0, 0.0, 0.0], loop))


@dataclass(frozen=True)
class NonlinearResult:
    """One scenario on the nonlinear magnet (SI)."""

    scenario: str
    min_gap: float
    min_gap_time: float
    peak_coil_current: float
    peak_gap_error: float
    final_gap_error: float
    saturated: bool
    crashed: bool
    dropped: bool
    end_time: float
    nominal_gap: float
    coil_limit: float
    t: np.ndarray = field(repr=False)
    gap: np.ndarray = field(repr=False)
    coil: np.ndarray = field(repr=False)
    failure: str = ""  # why the simulation stopped early without contact or drop ("" if it did not)

    @property
    def passed(self) -> bool:
        """Levitation held to the horizon: no rail contact, no drop beyond twice the nominal gap, no runaway."""
        return not (self.crashed or self.dropped or self.failure)

    def to_dict(self) -> dict:
        return {"min_gap": self.min_gap, "min_gap_time": self.min_gap_time, "peak_coil_current": self.peak_coil_current,
                "peak_gap_error": self.peak_gap_error, "final_gap_error": self.final_gap_error,
                "saturated": self.saturated, "crashed": self.crashed, "dropped": self.dropped, "failure": self.failure, "passed": self.passed,
                "end_time": self.end_time, "nominal_gap": self.nominal_gap, "coil_limit": self.coil_limit}


def simulate_nonlinear_module(structure: LoopStructure, gains, plant: OperatingPoint, loop, scenario: Scenario,
                              coil_limit: float, *, max_step: float = 0.02, samples: int = 2000,
                              max_calls: int = 200_000, method: str = "LSODA") -> NonlinearResult:
    """Simulate the module loop on the nonlinear magnet from its equilibrium.

    Parameters
    ----------
    structure, gains, loop
        The loop structure, [Ka, Kv, Ki, Kf] and loop dynamics, as for the linear closed loop.
    plant
        Operating point with gap, ampere_turns, magnet_constant and force (F0).
    scenario
        Piecewise-linear (Fd, g) inputs.
    coil_limit
        Control-coil ampere-turn limit; the coil's share saturates at +-coil_limit.
    max_calls
        Budget of right-hand-side evaluations (a count, never the wall clock: the verdict
        does not depend on the machine or its load). A run that exceeds it stops there and
        is recorded as a failure (``failure``), with the input segments completed before it.
    method
        A stiff-capable solve_ivp method; it gets the Jacobian of the right-hand side
        (the loop's fast coil, sensor and Pade poles make explicit steps tiny). Radau takes
        over a segment it fails on (segments, events, fallback and budget: the one driver of
        :mod:`._integrate`, as for the 12-module car).

    Raises
    ------
    ValueError
        When the operating point has no nonlinear magnet (no nominal gap).
    """
    if not plant.has_nonlinear_model:
        raise ValueError("the nonlinear magnet needs plant.nominal_gap (and Kz, KIc or first principles)")
    Ac, Bc, Cc, Dc = controller_matrices(structure, gains, loop)
    m, K, z0, I0, F0 = plant.mass, plant.magnet_constant, plant.gap, plant.ampere_turns, plant.force
    coil_row, sc_row = OUT["coil_ampere_turns"], OUT["sc_ampere_turns"]
    d_coil, d_sc = Dc[coil_row, 0], Dc[sc_row, 0]
    d = d_coil + d_sc

    def acceleration(gap, coil0, sc0, Fd):
        """The algebraic loop m a = F(z, I(a)) - F0 + Fd, with I affine in a: a quadratic on the unsaturated branch."""
        I1 = I0 + coil0 + sc0
        per = magnet_force(K, 1.0, gap)  # K / z^2: the force law's coefficient of I^2 at this gap
        alpha, beta, gamma = per * d * d, 2 * per * I1 * d - m, per * I1**2 - F0 + Fd
        disc = beta * beta - 4 * alpha * gamma
        if disc >= 0 and beta < 0:
            a = 2 * gamma / (-beta + math.sqrt(disc))  # the root that continues the linearization
            coil = coil0 + d_coil * a
            if abs(coil) <= coil_limit:
                return a, coil
        # Saturated: the coil no longer depends on a; the superconductor's share may (it does not in practice).
        coil = math.copysign(coil_limit, coil0 + d_coil * (-gamma / beta if beta else 0.0))
        I2 = I0 + coil + sc0
        a = (magnet_force(K, I2, gap) - F0 + Fd) / m
        for _ in range(20):
            if d_sc == 0:
                break
            a = (magnet_force(K, I2 + d_sc * a, gap) - F0 + Fd) / m
        return a, coil

    def arguments(X, u):
        Fd, g = float(u[0]), float(u[1])  # Python floats: the scalar algebra here is most of the run time
        gap = force_gap(z0 + g - X[0], z0)
        return gap, Cc[coil_row] @ X + Dc[coil_row, 1] * g, Cc[sc_row] @ X + Dc[sc_row, 1] * g, Fd

    def solve_acceleration(X, u):
        gap, coil0, sc0, Fd = arguments(X, u)
        a, coil = acceleration(gap, coil0, sc0, Fd)
        return a, coil, gap

    def rhs(X, u):
        a, _, _ = solve_acceleration(X, u)
        return Ac @ X + Bc[:, 0] * a + Bc[:, 1] * float(u[1])

    e0 = -np.eye(Ac.shape[0])[0]  # d gap / d X (the gap is z0 + g - x)
    steps = (1e-7 * z0, 1e-7 * max(I0, 1.0), 1e-7 * max(I0, 1.0))

    def jac(X, u):
        # a depends on X only through the gap and the two currents the controller commands (each
        # linear in X): central differences in those three scalars, chained through their rows.
        args = list(arguments(X, u))
        grad = np.zeros_like(X)
        for k, (h, row) in enumerate(zip(steps, (e0, Cc[coil_row], Cc[sc_row]))):
            hi, lo = list(args), list(args)
            hi[k] += h
            lo[k] -= h
            grad += (acceleration(*hi)[0] - acceleration(*lo)[0]) / (2 * h) * row
        return Ac + np.outer(Bc[:, 0], grad)

    def gap(X, u):
        return z0 + u[1] - X[0]

    run = integrate(rhs, jac, gap, linear_segments(scenario.times, scenario.values), np.zeros(Ac.shape[0]), z0, samples=samples,
                    max_step=max_step, max_calls=max_calls, method=method, state_names=tuple(structure.state_names))
    run, signals = run.signals(solve_acceleration)
    t = run.t
    gaps, coils = np.empty(len(t)), np.empty(len(t))
    saturated = False
    for j, (_, coil, gap_j) in enumerate(signals):
        gaps[j], coils[j] = gap_j, coil
        saturated |= abs(coil) >= coil_limit * (1 - 1e-12)
    if run.crashed and run.on_event:
        gaps[-1] = 0.0  # the event located contact; the solver's last state is on it to its tolerance
    i_min = int(np.argmin(gaps))
    errors = gaps - z0
    return NonlinearResult(scenario.name, float(gaps[i_min]), float(t[i_min]), float(np.max(np.abs(coils))),
                           float(np.max(np.abs(errors))), float(errors[-1]), bool(saturated), run.crashed, run.dropped, float(t[-1]),
                           z0, coil_limit, t, gaps, coils, run.failure)
