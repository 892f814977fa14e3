"""The vehicle on the nonlinear magnets: the coupled carriers (body, frames), F_i = K_i I_i^2 / z_i^2 at every module, saturating coils.

The carriers are the linear multibody model of :mod:`._coupled` (small angles: the axis rows J of
:func:`~maglev_opt.vehicle.magnet_geometry` are the first-order projection of each carrier's (z, y, phi,
theta, psi) onto each magnet axis, and the mass matrix, passive springs and dampers are constant).
What is nonlinear is every module's magnet and coil:

* module i pulls along its axis with F_i = K_m (I0 + c_i + s_i)^2 / gap_i^2 - F0/n, the preload
  F0/n being what holds the car at the equilibrium (as the single-module simulation takes it);
  gap_i = z0_i + g_i - J_i q. Module i carries the share s_i/n of the problem's loop (s_i = 1 for
  identical modules, ``body.current_shares``) at its own gap z0_i and the loop's I0: F0 s_i/n,
  2 F0 s_i/(n z0_i) and 2 F0 s_i/(n I0) are exactly the linear model's ``body.magnets``;
* c_i, the module's control-coil ampere-turns, is the channels' allocation channels.T @ coil_ch
  clipped at +-coil_limit; s_i = channels.T @ sc_ch, the superconducting share, is not clipped;
* the channel controllers are the one loop description on a unit mass with no magnet
  (:func:`~maglev_opt.vehicle.controller_matrices`), wired as :func:`~maglev_opt.vehicle.coupled_vehicle`
  wires them: channel j sees w_j . (J q, J q', J q'', g) and its states evolve linearly (no
  anti-windup, as in the single-module simulation).

The accelerometers close an algebraic loop through q'' when the coil command feeds the
acceleration through (an ideal loop, no coil lag or sensor filter): q'' then solves
M q'' = L u - K_p q + R_p g - C_p q' + J^T F(q'') with F depending on q'' through the clipped coil
command (the fringing-field spring acts on the magnet-to-rail misalignment: K_p q - R_p g, see
:class:`~maglev_opt.vehicle.VehicleBody`). It is solved by Newton's method on that 5-dimensional residual
to machine precision (|dq''| below 1e-13 of its scale, at most 50 iterations, else the run stops with a failure);
without feedthrough (coil lag or sensor filter present) q'' is explicit and no iteration runs.

A normal-conducting magnet (``structure.normal_conducting``, with its ``coil``) has no control coil: each magnet's
flux linkage is a state, its current lambda / L(z), its chopper's voltage and its command clipped at their limits
(:class:`~maglev_opt.vehicle._car.Coils`); the force is its flux's, so q'' is explicit and no iteration runs.

The equations are written once, in :mod:`._car` (the linear car of :func:`~maglev_opt.vehicle.coupled_vehicle` is the
same wiring with the linearized magnets); the solver's Jacobian is CasADi's, of those equations (through the
implicit-function theorem on the acceleration loop where it is algebraic).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import casadi as ca
import numpy as np
import scipy.sparse

from ..analysis.responses import Scenario, simulate
from ..model.closed_loop import BufferedFunction, LoopStructure
from ..model.magnet import OperatingPoint
from ._car import CarParameters, Coils, Magnets, car_equations, magnet_of_channel
from ._geometry import VehicleBody
from ._integrate import RunStopped, Segment, integrate, linear_segments
from ._passing import passing_step
from ._scenarios import vehicle_scenarios

LOAD_NAMES = ("Fz", "Fy")
NONLINEAR_VEHICLE_UNITS = {
    "min_gap": "m", "min_gap_time": "s", "peak_gap_error": "m", "final_gap_error": "m", "peak_coil_current": "A",
    "peak_sc_current": "A", "end_time": "s", "nominal_gap": "m", "coil_limit": "A", "worst_min_gap": "m",
    "worst_peak_gap_error": "m", "worst_peak_coil_current": "A", "wall_time_s": "s", "rhs_calls": "1",
}
#: A normal-conducting car's circuits, beside NONLINEAR_VEHICLE_UNITS.
VEHICLE_CIRCUIT_UNITS = {"peak_voltage": "V", "peak_current": "A", "worst_peak_voltage": "V"}


class _AlgebraicLoopFailure(RunStopped):
    """Newton's method on the acceleration loop did not converge (recorded as a failure, never raised out)."""


@dataclass(frozen=True)
class GuidewaySteps:
    """A guideway step met by each module at its own time: g_i(t) = heights[i] for t >= arrival[i], 0 before; no loads (SI)."""

    name: str
    arrival: np.ndarray  # (n_modules,) s
    heights: np.ndarray  # (n_modules,) m, along each magnet's axis
    horizon: float
    description: str = ""


def nonlinear_vehicle_scenarios(problem, body: VehicleBody) -> dict:
    """The coupled vehicle's scenarios for the nonlinear run: the study's gust, descent and lateral gust, and the passing step.

    The first three are :func:`~maglev_opt.vehicle.vehicle_scenarios` as the coupled study builds them (inputs
    Fz, Fy, g1..g12; the guideway along each magnet axis is cos(cant) times the vertical one). ``step_passing``
    is the study's passing step: module i meets the problem's step at t_i = (X_front - X_i) / V at the ride
    speed, its height along the axis step height x cos(cant), held to the step horizon after the last arrival.
    """
    n = body.geometry.axis_rows.shape[0]
    factor = body.vertical
    names = SimpleNamespace(input_names=LOAD_NAMES + tuple(f"g{i + 1}" for i in range(n)))
    out = dict(vehicle_scenarios(problem, names, factor))
    station = body.geometry.positions[:, 0]
    arrival = (station.max() - station) / problem.section("ride").speed
    heights = problem.scenarios.step.height * factor
    out["step_passing"] = GuidewaySteps("step_passing", arrival, heights, problem.scenarios.step.horizon + float(arrival.max()),
                                        "guideway step passing under the moving car")
    return out


def input_segments(scenario, n_modules: int) -> list[Segment]:
    """(t0, t1, u(t0+), du/dt) per interval on which the inputs (loads, g_1..g_n) are linear."""
    n_u = len(LOAD_NAMES) + n_modules
    if isinstance(scenario, GuidewaySteps):
        arrival = np.asarray(scenario.arrival, dtype=float)
        knots = np.unique(np.concatenate([[0.0, scenario.horizon], arrival[(arrival > 0) & (arrival < scenario.horizon)]]))
        out = []
        for t0, t1 in zip(knots[:-1], knots[1:]):
            u = np.zeros(n_u)
            u[len(LOAD_NAMES):] = np.where(arrival <= t0, scenario.heights, 0.0)
            out.append(Segment(float(t0), float(t1), u, np.zeros(n_u)))
        return out
    values = np.asarray(scenario.values, dtype=float)
    if values.shape[1] != n_u:
        raise ValueError(f"scenario {scenario.name!r} has {values.shape[1]} inputs; the vehicle takes {n_u} (Fz, Fy, g1..g{n_modules})")
    return linear_segments(scenario.times, values)


def _numeric(a) -> ca.DM:
    """A car matrix as a CasADi constant without its zeros (the car's Jacobian keeps the carriers' sparsity)."""
    return ca.sparsify(ca.DM(np.atleast_2d(np.asarray(a, dtype=float))))


class _Compiled:
    """A Function of the car evaluated on owned buffers (:class:`~maglev_opt.model.closed_loop.BufferedFunction`);
    each output comes back as a numpy array of its own shape (a column as 1-D), or a scipy CSC matrix (``sparse``)."""

    def __init__(self, inputs, outputs):
        function = ca.Function("car", inputs, outputs)
        self.function = BufferedFunction(function)
        # (shape, CCS row indices, column pointers, dense triplet, whether the nonzeros already are the dense column)
        self._layout = []
        for i in range(len(outputs)):
            sp = function.sparsity_out(i)
            rows, cols = sp.get_triplet()
            self._layout.append((sp.shape, np.asarray(sp.row()), np.asarray(sp.colind()), (np.asarray(rows, int), np.asarray(cols, int)),
                                 sp.size2() == 1 and sp.is_dense()))

    def __call__(self, *args, sparse: bool = False) -> list:
        out = []
        for values, (shape, row, colind, triplet, dense_column) in zip(self.function(*args), self._layout):
            if sparse:
                out.append(scipy.sparse.csc_matrix((values, row, colind), shape=shape))
            elif dense_column:
                out.append(values)
            else:
                full = np.zeros(shape)
                full[triplet] = values
                out.append(full[:, 0] if shape[1] == 1 else full)
        return out


class NonlinearVehicleModel:
    """The right-hand side, its Jacobian and the module signals of the nonlinear vehicle (see the module docstring).

    The equations are the one car of :mod:`._car` with the magnets' force law (:class:`~maglev_opt.vehicle._car.Magnets`),
    compiled for this car's numbers: ``rhs`` and ``jacobians`` are CasADi Functions of (X, u), the Jacobian sparse
    by construction (a carrier's states only see its own magnets and channels).

    States X = (q, q', controller states of channel 1, 2, ...) in the order of
    :func:`~maglev_opt.vehicle.coupled_vehicle`; inputs u = (Fz, Fy, g_1..g_n), all deviations from the equilibrium.
    """

    def __init__(self, structure: LoopStructure, gains, plant: OperatingPoint, loop, body: VehicleBody, coil_limit: float,
                 channels=None, coil=None):
        if not plant.has_nonlinear_model:
            raise ValueError("the nonlinear magnet needs plant.nominal_gap (and Kz, KIc or first principles)")
        J = np.asarray(body.geometry.axis_rows, dtype=float)
        n_mod, n_dof = J.shape
        Wc = np.eye(n_mod) if channels is None else np.atleast_2d(np.asarray(channels, dtype=float))
        n_ch = Wc.shape[0]
        if Wc.shape[1] != n_mod:
            raise ValueError(f"channels must have {n_mod} columns (one per module), not {Wc.shape[1]}")
        gains = np.asarray(gains, dtype=float)
        per_channel = np.tile(gains, (n_ch, 1)) if gains.ndim == 1 else gains
        if per_channel.shape != (n_ch, 4):
            raise ValueError(f"gains must be one [Ka, Kv, Ki, Kf] or one row per channel ({n_ch}), not {gains.shape}")
        n_c = structure.controller.n_states - 2
        if structure.normal_conducting and coil is None:
            raise ValueError("a normal-conducting car needs its magnets' coil (NormalConductingCoil)")
        N = 2 * n_dof + n_ch * n_c + (n_mod if structure.normal_conducting else 0)
        self.n_modules, self.n_dof, self.n_channels, self.n_states = n_mod, n_dof, n_ch, N
        self.J, self.channels, self.coil_limit = J, Wc, float(coil_limit)
        # Each module: its share of the problem's magnet at its own gap and the loop's ampere-turns, so its
        # F0 s_i/n, Kz_i and KIc_i are the linear model's body.magnets.
        self.z0 = np.array([m.gap for m in body.layout.magnets], dtype=float)
        self.I0 = float(plant.ampere_turns)
        self.F_m = float(plant.force) / body.layout.n_lifting * body.current_shares
        self.K_m = self.F_m * self.z0**2 / self.I0**2  # K_i = F_i z0_i^2 / I0^2: the preload cancels exactly at rest
        # Newton's tolerance (the algebraic loop): 1e-13 of the larger of |q''| and the preload's acceleration of the body.
        self._a_ref = float(np.sum(self.F_m)) / float(np.max(np.diag(body.mass_matrix)))
        params = CarParameters(ca.DM(per_channel.T), ca.DM(np.asarray(loop, dtype=float)), *(_numeric(a) for a in (
            body.mass_matrix, J, Wc, body.passive_stiffness, body.passive_damping, body.load_rows, body.passive_rail)))
        self.coil = coil
        if structure.normal_conducting:  # each magnet's coil the problem's, its flux linkage a state (Coils)
            self.coil_limit = coil.turns * (coil.current_limit - coil.bias_current)
            magnets = Coils(ca.DM(self.F_m), ca.DM(self.z0), coil)
        else:
            magnets = Magnets(ca.DM(self.F_m), ca.DM(self.z0), self.I0, self.coil_limit)
        per_module = magnet_of_channel(Wc) if structure.normal_conducting else None
        car = car_equations(structure, params, magnets, n_mod, n_dof, n_ch, per_module)
        X, U, W, sig = car.X, car.U, car.W, car.signals
        self.signal_names = ("gap", "coil", "coil_command", "sc") + (("voltage", "current") if coil is not None else ())
        signals = ca.vertcat(*[sig[k] for k in self.signal_names])
        # The accelerometers reach the magnets' force straight through (no coil lag, no sensor filter, the hybrid
        # magnet): q'' then solves an algebraic loop through the clipped coil and the force law, iterated by Newton's
        # method (_newton). A normal-conducting magnet's force is its flux's: the loop goes through its state.
        self.algebraic = bool(ca.depends_on(sig["force"], W))
        # Evaluated on owned numpy buffers (CasADi's FunctionBuffer): a plain call converts its arguments, 30-70 us
        # against the evaluation's 1-2 us, and the integrator calls these thousands of times a run.
        if self.algebraic:
            self._residual = _Compiled([X, U, W], [car.residual, ca.jacobian(car.residual, W)])
            parts = [car.xdot, car.residual]
            self._parts = _Compiled([X, U, W], [ca.jacobian(e, v) for e in parts for v in (X, U, W)])
            self._xdot = _Compiled([X, U, W], [car.xdot])
            self._signals = _Compiled([X, U, W], [signals])
        else:
            xdot, solved_signals, acceleration = car.explicit(car.xdot, signals, W)
            self._rhs = _Compiled([X, U], [xdot])
            self._jac = _Compiled([X, U], [ca.jacobian(xdot, X), ca.jacobian(xdot, U)])
            self._signals = _Compiled([X, U], [solved_signals, acceleration])
        controller = (structure if per_module is not None else structure.controller).state_names[2:]
        self.state_names = (body.dof_names + tuple(f"d{d}" for d in body.dof_names)
                            + tuple(f"{s}_{c + 1}" for c in range(n_ch) for s in controller)
                            + (tuple(f"flux_{i + 1}" for i in range(n_mod)) if structure.normal_conducting and per_module is None else ()))
        self.newton_iterations = 0  # total over all solves (diagnostic)

    # ----------------------------------------------------------------- the algebraic loop
    def _newton(self, X: np.ndarray, u: np.ndarray) -> np.ndarray:
        """q'' solving the car's residual R(X, u, q'') = 0: Newton's method, then, if it did not converge, Newton with
        backtracking on |R|.

        At the coil's clip the residual has a kink, where full Newton steps can cycle between the saturated and
        unsaturated pieces (a guideway step on an ideal loop saturates at once); the damped pass cannot cycle.
        """
        def residual(W):
            return self._residual(X, u, W)[0]

        for damped in (False, True):
            W = np.zeros(self.n_dof)
            for _ in range(50):
                R, dR = self._residual(X, u, W)
                step = np.linalg.solve(dR, R)
                lam = 1.0
                if damped:
                    norm = float(np.linalg.norm(R))
                    while lam >= 1e-8 and np.linalg.norm(residual(W - lam * step)) > (1.0 - 1e-4 * lam) * norm:
                        lam *= 0.5
                    lam = max(lam, 1e-8)
                W = W - lam * step
                self.newton_iterations += 1
                if lam * np.abs(step).max() <= 1e-13 * max(self._a_ref, float(np.abs(W).max())):
                    return W
        raise _AlgebraicLoopFailure("Newton's method on the acceleration feedback loop did not converge in 50 iterations, "
                                    "with or without backtracking")

    def rhs(self, X: np.ndarray, u: np.ndarray) -> np.ndarray:
        if self.algebraic:
            return self._xdot(X, u, self._newton(X, u))[0]
        return self._rhs(X, u)[0]

    def jacobians(self, X: np.ndarray, u: np.ndarray, sparse: bool = False):
        """(d rhs / dX, d rhs / du): CasADi's, of the car's equations (exact up to round-off); q'' of an algebraic loop
        by the implicit-function theorem on its residual. ``sparse``: scipy CSC matrices (for a sparse stiff solver)."""
        if self.algebraic:
            W = self._newton(X, u)
            fX, fU, fW, RX, RU, RW = self._parts(X, u, W)
            A = fX - fW @ np.linalg.solve(RW, RX)
            B = fU - fW @ np.linalg.solve(RW, RU)
            return (scipy.sparse.csc_matrix(A), scipy.sparse.csc_matrix(B)) if sparse else (A, B)
        return self._jac(X, u, sparse=sparse)

    def signals(self, X: np.ndarray, u: np.ndarray) -> dict:
        """Per-module gap (unclamped), control-coil ampere-turns (clipped), its unclipped command, superconducting share; q''.
        A normal-conducting magnet: ``coil`` its ampere-turns' swing N (I - I0), ``coil_command`` the channels' allocated
        command's coil part, and its chopper's ``voltage`` and coil ``current`` [A]."""
        n = self.n_modules
        if self.algebraic:
            W = self._newton(X, u)
            values, = self._signals(X, u, W)
        else:
            values, W = self._signals(X, u)
        out = {name: values[k * n:(k + 1) * n] for k, name in enumerate(self.signal_names)}
        return out | {"acceleration": W}


@dataclass(frozen=True)
class NonlinearVehicleResult:
    """One scenario of the 12-module vehicle on the nonlinear magnets (SI; per-module arrays in module order 1..n)."""

    scenario: str
    structure: str  # "decentralized" (channels = I) or "n channels"
    min_gap: np.ndarray  # (n,) smallest gap of each module
    min_gap_time: np.ndarray  # (n,)
    peak_gap_error: np.ndarray  # (n,) largest |gap - z0|
    final_gap_error: np.ndarray  # (n,) gap - z0 at the end
    peak_coil_current: np.ndarray  # (n,) largest |control-coil ampere-turns| (after the clip)
    peak_sc_current: np.ndarray  # (n,) largest |superconducting share|
    saturated: np.ndarray  # (n,) bool: the module's coil reached its limit
    crashed: bool  # a module's gap fell to CONTACT x z0 (rail contact)
    dropped: bool  # a module's gap exceeded 2 z0
    end_time: float
    nominal_gap: np.ndarray  # (n,) each module's z0
    coil_limit: float
    t: np.ndarray = field(repr=False)
    gap: np.ndarray = field(repr=False)  # (len(t), n)
    coil: np.ndarray = field(repr=False)  # (len(t), n) clipped control-coil ampere-turns
    sc: np.ndarray = field(repr=False)  # (len(t), n)
    q: np.ndarray = field(repr=False)  # (len(t), 5) body coordinates (z, y, phi, theta, psi)
    failure: str = ""  # why the run stopped early without contact or drop ("" if it did not)
    failed_module: int | None = None  # the module (1-based) whose gap hit contact or drop
    rhs_calls: int = 0
    wall_time_s: float = 0.0
    #: A normal-conducting car's chopper voltages and coil currents [A], (len(t), n); None for the hybrid magnet.
    voltage: np.ndarray | None = field(default=None, repr=False)
    current: np.ndarray | None = field(default=None, repr=False)

    @property
    def passed(self) -> bool:
        """Levitation held to the horizon at every module: no rail contact, no drop, no runaway or exhausted budget."""
        return not (self.crashed or self.dropped or self.failure)

    @property
    def any_saturated(self) -> bool:
        return bool(np.any(self.saturated))

    def to_dict(self) -> dict:
        per = lambda a: [float(x) for x in a]  # noqa: E731
        return {"scenario": self.scenario, "structure": self.structure, "passed": self.passed,
                "crashed": self.crashed, "dropped": self.dropped, "failure": self.failure, "failed_module": self.failed_module,
                "saturated": [bool(s) for s in self.saturated], "any_saturated": self.any_saturated,
                "min_gap": per(self.min_gap), "min_gap_time": per(self.min_gap_time), "peak_gap_error": per(self.peak_gap_error),
                "final_gap_error": per(self.final_gap_error), "peak_coil_current": per(self.peak_coil_current),
                "peak_sc_current": per(self.peak_sc_current),
                "worst_min_gap": float(self.min_gap.min()), "worst_peak_gap_error": float(self.peak_gap_error.max()),
                "worst_peak_coil_current": float(self.peak_coil_current.max()),
                "end_time": self.end_time,
                "nominal_gap": float(self.nominal_gap[0]) if np.all(self.nominal_gap == self.nominal_gap[0]) else per(self.nominal_gap), "coil_limit": self.coil_limit,
                "rhs_calls": self.rhs_calls, "wall_time_s": self.wall_time_s,
                "units": NONLINEAR_VEHICLE_UNITS | (VEHICLE_CIRCUIT_UNITS if self.voltage is not None else {})} | (
                {"peak_voltage": per(np.abs(self.voltage).max(axis=0)), "peak_current": per(self.current.max(axis=0)),
                 "worst_peak_voltage": float(np.abs(self.voltage).max())} if self.voltage is not None else {})


def simulate_nonlinear_vehicle(structure: LoopStructure, gains, plant: OperatingPoint, loop, body: VehicleBody,
                               scenario: Scenario | GuidewaySteps, coil_limit: float, *, channels=None, samples: int = 2000,
                               max_step: float = 0.02, rtol: float = 1e-7, atol: float = 1e-9, max_calls: int = 200_000,
                               method: str = "LSODA", coil=None) -> NonlinearVehicleResult:
    """Simulate the coupled vehicle on the nonlinear magnets from its equilibrium (see the module docstring).

    Parameters
    ----------
    structure, gains, loop
        The loop structure and dynamics; ``gains`` one [Ka, Kv, Ki, Kf] for every channel or one row per channel.
    plant
        The problem's operating point (gap, ampere_turns, magnet_constant, force); each module carries 1/n of it.
    body
        The rigid body (:func:`~maglev_opt.vehicle.vehicle_body`).
    scenario
        A piecewise-linear :class:`~maglev_opt.analysis.responses.Scenario` with inputs (Fz, Fy, g1..gn), as
        :func:`~maglev_opt.vehicle.vehicle_scenarios` builds them, or :class:`GuidewaySteps` (a step met by each
        module at its own time); :func:`nonlinear_vehicle_scenarios` gives the problem's.
    coil_limit
        Control-coil ampere-turn limit of each module (the module commands the loop's ampere-turns: K_m = K/n at I0).
    channels
        (n_channels, n) module combinations (default: identity, decentralized), as for ``coupled_vehicle``.
    samples
        Output samples over the horizon (each input segment gets its share, its end included).
    max_step, rtol, atol
        solve_ivp's settings; atol applies to every state (m, rad, and the controller's m s, A). 1e-9: the states
        a symmetric input leaves at zero carry rounding, which a tighter atol makes the solver resolve (measured on
        the worksheet car's descent: 25,235 evaluations at 1e-10, 1,873 at 1e-9; the peak gap error moves 3e-9 of
        itself).
    max_calls
        Budget of right-hand-side evaluations (a count, never the wall clock: the verdict is the same on any machine
        and under any load); a run that exceeds it stops there, recorded as a failure with what was simulated.
        ``wall_time_s`` in the result is a diagnostic only.
    method
        A stiff-capable solve_ivp method; it gets the analytic Jacobian. Radau takes over a segment LSODA fails on.
    """
    started = time.monotonic()
    model = NonlinearVehicleModel(structure, gains, plant, loop, body, coil_limit, channels, coil)
    n, nd, nL = model.n_modules, model.n_dof, len(LOAD_NAMES)
    z0 = model.z0

    def gaps(X, u):
        return z0 + u[nL:] - model.J @ X[:nd]

    run = integrate(model.rhs, lambda X, u: model.jacobians(X, u)[0], gaps, input_segments(scenario, n), np.zeros(model.n_states), z0,
                    samples=samples, max_step=max_step, rtol=rtol, atol=atol, max_calls=max_calls, method=method,
                    state_names=model.state_names)
    run, signals = run.signals(model.signals)
    t = run.t
    gap, coil, sc = (np.array([s[k] for s in signals]).reshape(len(t), n) for k in ("gap", "coil", "sc"))
    failed_module = None
    if run.on_event:
        failed_module = run.event_gap + 1  # the module whose event fired (the driver names it)
        if run.crashed:
            gap[-1, failed_module - 1] = 0.0  # on the rail (as the single module reports it): the event located contact
    i_min = np.argmin(gap, axis=0)
    errors = gap - z0
    saturated = np.max(np.abs(coil), axis=0) >= model.coil_limit * (1 - 1e-12)
    voltage = current = None
    if model.coil is not None:  # the chopper at its voltage, or the command at its current limit
        voltage, current = (np.array([s[k] for s in signals]).reshape(len(t), n) for k in ("voltage", "current"))
        saturated = (np.abs(voltage).max(axis=0) >= model.coil.voltage_limit * (1 - 1e-12)) | (current.max(axis=0) >= model.coil.current_limit * (1 - 1e-12))
    label = "decentralized" if channels is None or np.array_equal(model.channels, np.eye(n)) else f"{model.n_channels} channels"
    return NonlinearVehicleResult(
        scenario.name, label, gap.min(axis=0), t[i_min], np.abs(errors).max(axis=0), errors[-1], np.abs(coil).max(axis=0),
        np.abs(sc).max(axis=0), saturated, run.crashed, run.dropped, float(t[-1]), z0, model.coil_limit, t, gap, coil, sc,
        run.X[:, :nd], run.failure, failed_module, run.rhs_calls, time.monotonic() - started, voltage, current)


#: Small-signal agreement the nonlinear vehicle must reach with the linear coupled loop (relative to each signal's peak,
#: worst module): measured 1.2e-4 to 8.0e-4 on the worksheet's designs; what is left is the magnet's curvature (it grows
#: tenfold with a tenfold input).
AGREEMENT_TOLERANCE = 2e-3
#: The small-signal inputs: the problem's gust and passing step scaled down by these factors.
SMALL_SIGNAL = {"gust": 100.0, "step_passing": 1000.0}


def scaled_scenario(scenario: Scenario | GuidewaySteps, scale: float) -> Scenario | GuidewaySteps:
    """The same scenario with every input divided by ``scale``."""
    if isinstance(scenario, GuidewaySteps):
        return GuidewaySteps(f"{scenario.name} / {scale:g}", scenario.arrival, scenario.heights / scale, scenario.horizon,
                             scenario.description)
    return Scenario(f"{scenario.name} / {scale:g}", scenario.times, tuple(tuple(np.asarray(v) / scale) for v in scenario.values))


def linear_response(system, scenario: Scenario | GuidewaySteps) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) of the linear coupled loop in the same scenario, exact at its samples (matrix exponentials)."""
    if isinstance(scenario, GuidewaySteps):
        r = passing_step(system, scenario.arrival, scenario.heights, scenario.horizon)
    else:
        r = simulate(system, scenario, samples_per_second=5000.0)
    return r.t, r.y


def linear_agreement(result: NonlinearVehicleResult, system, t_ref: np.ndarray, y_ref: np.ndarray) -> dict:
    """Worst over the modules of max_t |nonlinear - linear| / max_t |linear|, for the gap errors and the coils.

    A module the scenario leaves (nearly) still in the linear loop (peak below 1e-6 of the busiest module's: a guidance
    magnet under a vertical gust, where it is zero by symmetry) is measured against the busiest module's peak instead:
    its own would divide by nothing."""
    out = {}
    n = result.gap.shape[1]
    for what, series in (("gap_error", result.gap - result.nominal_gap), ("coil", result.coil)):
        refs = [np.interp(result.t, t_ref, y_ref[:, system.output_names.index(f"{what}_{i + 1}")]) for i in range(n)]
        peaks = np.array([np.abs(ref).max() for ref in refs])
        busiest = float(peaks.max())
        worst = 0.0
        for i, ref in enumerate(refs):
            scale = peaks[i] if peaks[i] >= 1e-6 * busiest else busiest
            worst = max(worst, float(np.abs(series[:, i] - ref).max() / scale))
        out[what] = worst
    return out


#: The small-signal runs' solver settings: tight, so that what is measured is the model's difference, not the integrator's.
SMALL_SIGNAL_OPTIONS = {"rtol": 1e-9, "atol": 1e-12}


def small_signal_scenarios(scenarios: dict) -> dict:
    """The :data:`SMALL_SIGNAL` inputs: each of those scenarios scaled down (run them with :data:`SMALL_SIGNAL_OPTIONS`)."""
    return {name: scaled_scenario(scenarios[name], scale) for name, scale in SMALL_SIGNAL.items() if name in scenarios}


def small_signal_agreement(system, scenarios: dict, simulate_one) -> dict:
    """The nonlinear vehicle against the linear coupled loop ``system`` on the :data:`SMALL_SIGNAL` inputs.

    ``simulate_one(scenario, **solver_options)`` runs the nonlinear vehicle (or returns the run of that scenario with
    those options already made), with :data:`SMALL_SIGNAL_OPTIONS`.
    """
    out = {"tolerance": AGREEMENT_TOLERANCE, "measure": "worst module, max |nonlinear - linear| / max |linear|", "scenarios": {}}
    passed = True
    for name, small in small_signal_scenarios(scenarios).items():
        scale = SMALL_SIGNAL[name]
        nl = simulate_one(small, **SMALL_SIGNAL_OPTIONS)
        entry = {"scale": 1.0 / scale, "passed_levitation": nl.passed, "saturated": nl.any_saturated}
        if nl.passed:
            entry.update(linear_agreement(nl, system, *linear_response(system, small)))
        ok = nl.passed and not nl.any_saturated and max(entry.get("gap_error", np.inf), entry.get("coil", np.inf)) <= AGREEMENT_TOLERANCE
        entry["agrees"] = bool(ok)
        passed &= ok
        out["scenarios"][name] = entry
    out["agrees"] = bool(passed)
    return out
