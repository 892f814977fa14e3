"""A design on the nonlinear magnet F = K I^2 / z^2 with a saturating control coil (stiff solve_ivp, crash as an event, bounded cost).

The controller is the one loop description evaluated on a unit mass with no
magnet (see :mod:`._coupled`), so coil lag, sensor filter and delay carry over.
The load is the magnet's nominal force F0, so the model linearizes exactly to
the problem's (m, Kz, KIc) at (z0, I0).

A normal-conducting magnet (:func:`simulate_nonlinear_module` with a ``coil``) integrates its circuit: the flux
linkage lambda = L(z) I, L(z) = L0 z0 / z, with lambda' = V - R I (the back-EMF of the gap's motion is in lambda's
dependence on z), the force K (N I)^2 / z^2, the chopper's voltage V = R I + L0 wc (Ic - I) (R Ic without an inner
current loop) clipped to +-V_max and the command Ic to [0, I_max]. Its outer loop is the hybrid's ideal-coil
controller (the same gap, velocity, acceleration and integral law; the integrator the controller's state), so the
model linearizes exactly to the normal-conducting closed loop of model/closed_loop.py.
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
#: A normal-conducting magnet's circuit, beside NONLINEAR_UNITS.
CIRCUIT_UNITS = {"peak_voltage": "V", "peak_flux_density": "T", "peak_current": "A"}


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
    #: A normal-conducting magnet's circuit: the chopper's voltage |V|, the coil's current I [A] and the flux density
    #: at every sample (``coil`` is then the ampere-turns' swing N (I - I0); ``saturated``: the voltage or the command
    #: met its limit); None for the hybrid magnet.
    voltage: np.ndarray | None = field(default=None, repr=False)
    current: np.ndarray | None = field(default=None, repr=False)
    flux_density: np.ndarray | None = field(default=None, repr=False)

    @property
    def passed(self) -> bool:
        """Levitation held to the horizon: no rail contact, no drop beyond twice the nominal gap, no runaway."""
        return not (self.crashed or self.dropped or self.failure)

    def to_dict(self) -> dict:
        out = {"min_gap": self.min_gap, "min_gap_time": self.min_gap_time, "peak_coil_current": self.peak_coil_current,
               "peak_gap_error": self.peak_gap_error, "final_gap_error": self.final_gap_error,
               "saturated": self.saturated, "crashed": self.crashed, "dropped": self.dropped, "failure": self.failure, "passed": self.passed,
               "end_time": self.end_time, "nominal_gap": self.nominal_gap, "coil_limit": self.coil_limit}
        if self.voltage is not None:
            out.update(peak_voltage=float(np.max(np.abs(self.voltage))), peak_current=float(np.max(self.current)),
                       peak_flux_density=float(np.max(self.flux_density)))
        return out


def simulate_nonlinear_module(structure: LoopStructure, gains, plant: OperatingPoint, loop, scenario: Scenario,
                              coil_limit: float, *, max_step: float = 0.02, samples: int = 2000,
                              max_calls: int = 200_000, method: str = "LSODA", coil=None) -> NonlinearResult:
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
        Control-coil ampere-turn limit; the coil's share saturates at +-coil_limit (a normal-conducting magnet: unused,
        its ``coil`` carries the limits).
    coil
        A normal-conducting magnet's coil and chopper (:class:`~maglev_opt.schema.magnet.NormalConductingCoil`), for a
        ``structure`` of that magnet: the circuit of the module docstring.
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
    if structure.normal_conducting:
        if coil is None:
            raise ValueError("a normal-conducting magnet's module needs its coil (NormalConductingCoil)")
        return _normal_conducting_module(structure, gains, plant, loop, scenario, coil, max_step=max_step, samples=samples,
                                         max_calls=max_calls, method=method)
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


def _normal_conducting_module(structure: LoopStructure, gains, plant: OperatingPoint, loop, scenario: Scenario, coil, *,
                              max_step: float, samples: int, max_calls: int, method: str) -> NonlinearResult:
    """The module on a normal-conducting magnet's circuit (the module docstring): states the controller's (x, v, x3,
    sensor, delay) and the flux linkage lambda [V s]."""
    outer = structure.controller  # the same outer law, its coil ideal: Ic = Kf e_c + Kf x3
    Ac, Bc, Cc, Dc = controller_matrices(outer, gains, list(loop)[:3])
    command_row = Cc[OUT["coil_ampere_turns"]] + Cc[OUT["sc_ampere_turns"]]
    command_d = Dc[OUT["coil_ampere_turns"]] + Dc[OUT["sc_ampere_turns"]]
    m, K, z0, F0 = plant.mass, plant.magnet_constant, plant.gap, plant.force
    N, R, L0, I0 = coil.turns, coil.resistance, coil.inductance, coil.bias_current
    wc, v_max, i_max = coil.current_bandwidth, coil.voltage_limit, coil.current_limit
    flux_per_ampere_turn = coil.bias_flux_density / (I0 * N)
    n = Ac.shape[0]

    def signals(X, u):
        """(a, V, I, gap, clipped) at state X and inputs u: the force from the flux, then the law's voltage."""
        Fd, g = float(u[0]), float(u[1])
        gap = force_gap(z0 + g - X[0], z0)
        current = X[n] * gap / (L0 * z0)  # I = lambda / L(z)
        a = (magnet_force(K, N * current, gap) - F0 + Fd) / m
        wanted = I0 + (command_row @ X[:n] + command_d[0] * a + command_d[1] * g) / N
        # the current loop's reference is held within the coil's range; a voltage drive's command is its voltage R Ic,
        # limited by the chopper alone (its current is a state, held by the loop)
        command = min(max(wanted, 0.0), i_max) if coil.current_loop else wanted
        law = R * current + L0 * wc * (command - current) if coil.current_loop else R * command
        voltage = min(max(law, -v_max), v_max)
        return a, voltage, current, gap, (command != wanted) or (voltage != law)

    def rhs(X, u):
        a, voltage, current, _, _ = signals(X, u)
        out = np.empty(n + 1)
        out[:n] = Ac @ X[:n] + Bc[:, 0] * a + Bc[:, 1] * float(u[1])
        out[n] = voltage - R * current
        return out

    typical = np.concatenate([np.full(n, 1e-3 * z0), [L0 * I0]])

    def jac(X, u):
        # Central differences, column by column (the clipping makes the law piecewise; n + 1 is a handful of states).
        J = np.empty((n + 1, n + 1))
        for k in range(n + 1):
            h = 1e-7 * max(abs(X[k]), typical[k])
            hi, lo = X.copy(), X.copy()
            hi[k] += h
            lo[k] -= h
            J[:, k] = (rhs(hi, u) - rhs(lo, u)) / (2 * h)
        return J

    def gap_of(X, u):
        return z0 + u[1] - X[0]

    x0 = np.zeros(n + 1)
    x0[n] = L0 * I0  # lambda at rest: L(z0) I0
    names = tuple(outer.state_names) + ("flux_linkage",)
    run = integrate(rhs, jac, gap_of, linear_segments(scenario.times, scenario.values), x0, z0, samples=samples,
                    max_step=max_step, max_calls=max_calls, method=method, state_names=names)
    run, values = run.signals(signals)
    t = run.t
    voltage, current, gaps = (np.array([v[k] for v in values]) for k in (1, 2, 3))
    saturated = any(v[4] for v in values)
    if run.crashed and run.on_event:
        gaps[-1] = 0.0
    i_min = int(np.argmin(gaps))
    errors = gaps - z0
    swing = N * (current - I0)
    flux = flux_per_ampere_turn * N * current * z0 / force_gap(gaps, z0, np.maximum)  # B = mu0 N I / (2 z)
    return NonlinearResult(scenario.name, float(gaps[i_min]), float(t[i_min]), float(np.max(np.abs(swing))),
                           float(np.max(np.abs(errors))), float(errors[-1]), bool(saturated), run.crashed, run.dropped, float(t[-1]),
                           z0, N * (i_max - I0), t, gaps, swing, run.failure, voltage, current, flux)

