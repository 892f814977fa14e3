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
The solver's Jacobian is analytic (the implicit-function derivative of that solve).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from ..analysis.responses import Scenario, simulate
from ..model.closed_loop import OUTPUT_NAMES, LoopStructure
from ..model.magnet import OperatingPoint
from ._geometry import VehicleBody
from ._integrate import CONTACT, RunStopped, Segment, integrate, linear_segments
from ._nonlinear import controller_matrices
from ._passing import passing_step
from ._scenarios import vehicle_scenarios

OUT = {name: i for i, name in enumerate(OUTPUT_NAMES)}
LOAD_NAMES = ("Fz", "Fy")
NONLINEAR_VEHICLE_UNITS = {
    "min_gap": "m", "min_gap_time": "s", "peak_gap_error": "m", "final_gap_error": "m", "peak_coil_current": "A",
    "peak_sc_current": "A", "end_time": "s", "nominal_gap": "m", "coil_limit": "A", "worst_min_gap": "m",
    "worst_peak_gap_error": "m", "worst_peak_coil_current": "A", "wall_time_s": "s", "rhs_calls": "1",
}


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


class NonlinearVehicleModel:
    """The right-hand side, its analytic Jacobian and the module signals of the nonlinear vehicle (see the module docstring).

    States X = (q, q', controller states of channel 1, 2, ...) in the order of
    :func:`~maglev_opt.vehicle.coupled_vehicle`; inputs u = (Fz, Fy, g_1..g_n), all deviations from the equilibrium.
    """

    def __init__(self, structure: LoopStructure, gains, plant: OperatingPoint, loop, body: VehicleBody, coil_limit: float,
                 channels=None):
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
        n_c = structure.n_states - 2
        N = 2 * n_dof + n_ch * n_c
        self.n_modules, self.n_dof, self.n_channels, self.n_states = n_mod, n_dof, n_ch, N
        self.J, self.channels, self.coil_limit = J, Wc, float(coil_limit)
        self.M = np.asarray(body.mass_matrix, dtype=float)
        self.Kp, self.Cp = np.asarray(body.passive_stiffness, dtype=float), np.asarray(body.passive_damping, dtype=float)
        self.Rp = np.asarray(body.passive_rail, dtype=float)  # the spring pulls toward the rail, not toward inertial space
        self.L = np.asarray(body.load_rows, dtype=float)
        # Each module: its share of the problem's magnet at its own gap and the loop's ampere-turns, so its
        # F0 s_i/n, Kz_i and KIc_i are the linear model's body.magnets.
        self.z0 = np.array([m.gap for m in body.layout.magnets], dtype=float)
        self.I0 = float(plant.ampere_turns)
        # K_i, taken as F_i z0_i^2 / I0^2 (the same to round-off) so the preload cancels exactly at the equilibrium.
        self.F_m = float(plant.force) / body.layout.n_lifting * body.current_shares
        self.K_m = self.F_m * self.z0**2 / self.I0**2
        # Newton's tolerance: 1e-13 of the larger of |q''| and the preload's acceleration of the body.
        self._a_ref = float(np.sum(self.F_m)) / float(np.max(np.diag(self.M)))
        self._M_inv = np.linalg.inv(self.M)
        # Controller channel j: X_j = S_j X, with S_j's first rows w_j J on q and on q', then its own states.
        G_x, G_a, G_g = np.zeros((n_ch * n_c, N)), np.zeros((n_ch * n_c, n_dof)), np.zeros((n_ch * n_c, n_mod))
        H = {k: (np.zeros((n_ch, N)), np.zeros((n_ch, n_dof)), np.zeros((n_ch, n_mod))) for k in ("coil", "sc")}
        rows = {"coil": OUT["coil_ampere_turns"], "sc": OUT["sc_ampere_turns"]}
        for j in range(n_ch):
            Ac, Bc, Cc, Dc = controller_matrices(structure, per_channel[j], loop)
            w = Wc[j]
            wJ = w @ J
            S = np.zeros((n_c + 2, N))
            S[0, :n_dof] = wJ
            S[1, n_dof:2 * n_dof] = wJ
            S[2:, 2 * n_dof + j * n_c:2 * n_dof + (j + 1) * n_c] = np.eye(n_c)
            block = slice(j * n_c, (j + 1) * n_c)
            G_x[block] = (Ac @ S)[2:]
            G_a[block] = np.outer(Bc[2:, 0], wJ)
            G_g[block] = np.outer(Bc[2:, 1], w)
            for k, r in rows.items():
                H[k][0][j] = Cc[r] @ S
                H[k][1][j] = Dc[r, 0] * wJ
                H[k][2][j] = Dc[r, 1] * w
        self.G_x, self.G_a, self.G_g = G_x, G_a, G_g
        # Module shares: channels.T @ (channel outputs), affine in X, q'' and g.
        self.coil_x, self.coil_a, self.coil_g = (Wc.T @ m for m in H["coil"])
        self.sc_x, self.sc_a, self.sc_g = (Wc.T @ m for m in H["sc"])
        self.algebraic = bool(np.any(self.coil_a) or np.any(self.sc_a))
        self.state_names = (body.dof_names + tuple(f"d{d}" for d in body.dof_names)
                            + tuple(f"{s}_{c + 1}" for c in range(n_ch) for s in structure.state_names[2:]))
        self.newton_iterations = 0  # total over all solves (diagnostic)

    # ----------------------------------------------------------------- the algebraic loop and the forces
    def _solve(self, X: np.ndarray, u: np.ndarray, full: bool = True):
        """q'' and (when ``full``) every module's raw gap, clipped coil, sc, force, dF/dgap, dF/dI and unsaturated flag."""
        nd = self.n_dof
        q, dq = X[:nd], X[nd:2 * nd]
        loads, g = u[:len(LOAD_NAMES)], u[len(LOAD_NAMES):]
        raw_gap = self.z0 + g - self.J @ q
        # Trial steps may overshoot contact; keep the force finite there so the contact event can locate it.
        floor = 0.5 * CONTACT * self.z0
        gap = np.maximum(raw_gap, floor)
        coil0 = self.coil_x @ X + self.coil_g @ g
        sc0 = self.sc_x @ X + self.sc_g @ g
        base = self.L @ loads - self.Kp @ q + self.Rp @ g - self.Cp @ dq

        def forces(W):
            command = coil0 + self.coil_a @ W
            coil = np.minimum(np.maximum(command, -self.coil_limit), self.coil_limit)
            sc = sc0 + self.sc_a @ W
            current = self.I0 + coil + sc
            r = current / self.I0 * (self.z0 / gap)
            # F - F0/n = F0/n (r^2 - 1), r = (I / I0)(z0 / gap): no cancellation for small deviations.
            return command, coil, sc, self.F_m * (r - 1) * (r + 1), current

        at_zero = forces(np.zeros(nd))
        W = self._M_inv @ (base + self.J.T @ at_zero[3])
        if self.algebraic:
            W = self._newton(W, forces, base, gap)
        if not full:
            return W
        command, coil, sc, F_dev, current = forces(W) if self.algebraic else at_zero
        unsat = np.abs(command) < self.coil_limit
        F_nl = self.K_m * current**2 / gap**2
        dF_dgap = np.where(raw_gap > floor, -2 * F_nl / gap, 0.0)
        dF_dI = 2 * self.K_m * current / gap**2
        return W, raw_gap, coil, sc, F_nl, dF_dgap, dF_dI, unsat

    def _newton(self, W0: np.ndarray, forces, base: np.ndarray, gap: np.ndarray) -> np.ndarray:
        """q'' solving M q'' = base + J^T F(q''): Newton's method, then, if it did not converge, Newton with backtracking on |R|.

        At the coil's clip the residual has a kink, where full Newton steps can cycle between the saturated and
        unsaturated pieces (a guideway step on an ideal loop saturates at once); the damped pass cannot cycle.
        """
        def residual(W):
            return self.M @ W - base - self.J.T @ forces(W)[3]

        for damped in (False, True):
            W, R = W0, residual(W0)
            for _ in range(50):
                command, coil, sc, F_dev, current = forces(W)
                unsat = np.abs(command) < self.coil_limit
                dF_dI = 2 * self.K_m * current / gap**2
                dR = self.M - self.J.T @ ((dF_dI * unsat)[:, None] * self.coil_a + dF_dI[:, None] * self.sc_a)
                step = np.linalg.solve(dR, R)
                lam = 1.0
                if damped:
                    norm = float(np.linalg.norm(R))
                    while lam >= 1e-8 and np.linalg.norm(residual(W - lam * step)) > (1.0 - 1e-4 * lam) * norm:
                        lam *= 0.5
                    lam = max(lam, 1e-8)
                W = W - lam * step
                R = residual(W)
                self.newton_iterations += 1
                if lam * np.abs(step).max() <= 1e-13 * max(self._a_ref, float(np.abs(W).max())):
                    return W
        raise _AlgebraicLoopFailure("Newton's method on the acceleration feedback loop did not converge in 50 iterations, "
                                    "with or without backtracking")

    def rhs(self, X: np.ndarray, u: np.ndarray) -> np.ndarray:
        W = self._solve(X, u, full=False)
        nd = self.n_dof
        return np.concatenate([X[nd:2 * nd], W, self.G_x @ X + self.G_a @ W + self.G_g @ u[len(LOAD_NAMES):]])

    def jacobians(self, X: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(d rhs / dX, d rhs / du), analytic: q'' by the implicit-function theorem on its residual (exact up to round-off)."""
        W, raw_gap, coil, sc, F_nl, dF_dgap, dF_dI, unsat = self._solve(X, u)
        nd, N, nL = self.n_dof, self.n_states, len(LOAD_NAMES)
        # dI/dX, dI/dW, dI/dg per module: clipped coil (derivative 0 when saturated) plus the superconducting share.
        dI_dX = unsat[:, None] * self.coil_x + self.sc_x
        dI_dW = unsat[:, None] * self.coil_a + self.sc_a
        dI_dg = unsat[:, None] * self.coil_g + self.sc_g
        dgap_dX = np.zeros((self.n_modules, N))
        dgap_dX[:, :nd] = -self.J
        dF_dX = dF_dgap[:, None] * dgap_dX + dF_dI[:, None] * dI_dX
        dF_dg = np.diag(dF_dgap) + dF_dI[:, None] * dI_dg
        # R(W, X, u) = M W - L loads + Kp q - Rp g + Cp q' - J^T (F - F0/n) = 0
        dR_dW = self.M - self.J.T @ (dF_dI[:, None] * dI_dW)
        dR_dX = -self.J.T @ dF_dX
        dR_dX[:, :nd] += self.Kp
        dR_dX[:, nd:2 * nd] += self.Cp
        dR_du = np.hstack([-self.L, -self.J.T @ dF_dg - self.Rp])
        dW_dX = -np.linalg.solve(dR_dW, dR_dX)
        dW_du = -np.linalg.solve(dR_dW, dR_du)
        A = np.zeros((N, N))
        A[:nd, nd:2 * nd] = np.eye(nd)
        A[nd:2 * nd] = dW_dX
        A[2 * nd:] = self.G_x + self.G_a @ dW_dX
        B = np.zeros((N, nL + self.n_modules))
        B[nd:2 * nd] = dW_du
        B[2 * nd:] = self.G_a @ dW_du
        B[2 * nd:, nL:] += self.G_g
        return A, B

    def signals(self, X: np.ndarray, u: np.ndarray) -> dict:
        """Per-module gap (unclamped), control-coil ampere-turns (clipped), its unclipped command, superconducting share; q''."""
        W, raw_gap, coil, sc, *_ = self._solve(X, u)
        g = u[len(LOAD_NAMES):]
        command = self.coil_x @ X + self.coil_g @ g + self.coil_a @ W
        return {"gap": raw_gap, "coil": coil, "coil_command": command, "sc": sc, "acceleration": W}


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
                "rhs_calls": self.rhs_calls, "wall_time_s": self.wall_time_s, "units": dict(NONLINEAR_VEHICLE_UNITS)}


def simulate_nonlinear_vehicle(structure: LoopStructure, gains, plant: OperatingPoint, loop, body: VehicleBody,
                               scenario: Scenario | GuidewaySteps, coil_limit: float, *, channels=None, samples: int = 2000,
                               max_step: float = 0.02, rtol: float = 1e-7, atol: float = 1e-10, max_calls: int = 200_000,
                               method: str = "LSODA") -> NonlinearVehicleResult:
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
        solve_ivp's settings; atol applies to every state (m, rad, and the controller's m s, A).
    max_calls
        Budget of right-hand-side evaluations (a count, never the wall clock: the verdict is the same on any machine
        and under any load); a run that exceeds it stops there, recorded as a failure with what was simulated.
        ``wall_time_s`` in the result is a diagnostic only.
    method
        A stiff-capable solve_ivp method; it gets the analytic Jacobian. Radau takes over a segment LSODA fails on.
    """
    started = time.monotonic()
    model = NonlinearVehicleModel(structure, gains, plant, loop, body, coil_limit, channels)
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
        # the module whose event fired, each against its own z0 as the events are (the smallest gap is another
        # module's where the nominal gaps differ)
        margin = gap[-1] - CONTACT * z0 if run.crashed else 2 * z0 - gap[-1]
        failed_module = int(np.argmin(margin)) + 1
        if run.crashed:
            gap[-1, failed_module - 1] = 0.0  # on the rail (as the single module reports it): the event located contact
    i_min = np.argmin(gap, axis=0)
    errors = gap - z0
    saturated = np.max(np.abs(coil), axis=0) >= model.coil_limit * (1 - 1e-12)
    label = "decentralized" if channels is None or np.array_equal(model.channels, np.eye(n)) else f"{model.n_channels} channels"
    return NonlinearVehicleResult(
        scenario.name, label, gap.min(axis=0), t[i_min], np.abs(errors).max(axis=0), errors[-1], np.abs(coil).max(axis=0),
        np.abs(sc).max(axis=0), saturated, run.crashed, run.dropped, float(t[-1]), z0, model.coil_limit, t, gap, coil, sc,
        run.X[:, :nd], run.failure, failed_module, run.rhs_calls, time.monotonic() - started)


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


def small_signal_agreement(system, scenarios: dict, simulate_one) -> dict:
    """The nonlinear vehicle against the linear coupled loop ``system`` on the :data:`SMALL_SIGNAL` inputs.

    ``simulate_one(scenario, **solver_options)`` runs the nonlinear vehicle; the runs use tight tolerances so
    that what is measured is the model's difference, not the integrator's.
    """
    out = {"tolerance": AGREEMENT_TOLERANCE, "measure": "worst module, max |nonlinear - linear| / max |linear|", "scenarios": {}}
    passed = True
    for name, scale in SMALL_SIGNAL.items():
        if name not in scenarios:
            continue
        small = scaled_scenario(scenarios[name], scale)
        nl = simulate_one(small, rtol=1e-9, atol=1e-12)
        entry = {"scale": 1.0 / scale, "passed_levitation": nl.passed, "saturated": nl.any_saturated}
        if nl.passed:
            entry.update(linear_agreement(nl, system, *linear_response(system, small)))
        ok = nl.passed and not nl.any_saturated and max(entry.get("gap_error", np.inf), entry.get("coil", np.inf)) <= AGREEMENT_TOLERANCE
        entry["agrees"] = bool(ok)
        passed &= ok
        out["scenarios"][name] = entry
    out["agrees"] = bool(passed)
    return out
