"""The 12-module car with a digital controller in the loop: the analog car, a zero-order hold on every module's commands,
the loop delay in samples, and the guideway met by each module at its own time (exact inside a sample period).

The analog side is the coupled rigid body of :mod:`._coupled` without its continuous controller: every module's
magnet (linearized, or K_m I^2 / gap^2 with ``nonlinear``), its control coil's lag and its three anti-aliasing
filters (gap, velocity, acceleration), as the single-module sampled loop (:mod:`maglev_opt.model.sampled`) has them.
The digital law (:class:`~maglev_opt.model.sampled.VehicleLaw`, the same operations as the exported C) samples every
module's filtered sensors at t_k^-, and its commands reach the coils ``computation_delay`` samples later plus the
transport delay (whole samples in a buffer, the fraction by splitting the period).

Between samples the inputs are piecewise linear with jumps (a guideway step arrives at module i at
t_i = (X_front - X_i) / V, generally inside a period): every period is split at the delay's fraction and at every
arrival or breakpoint inside it, and each piece is propagated by the exact exponential of the augmented matrix
[[A, B_u, B_w, B_f, 0, 0], [0...], [.., I (w' = s_w)], [.., I (f' = s_f)], [0...]] (x, held command, scenario
input and its slope, module force correction and its slope). Linear: exact. Nonlinear: the magnets' departure from
their linearization enters as the force correction f, linear in time over each of ``substeps`` sub-pieces, by a
predictor and two trapezoidal correctors (an exponential trapezoidal rule: second order in the sub-piece, with the
linear part exact; checked against an adaptive integrator in tests/test_export_car.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..linalg import expm_balanced
from ..model.closed_loop import BufferedFunction, LoopStructure
from ..model.magnet import CONTACT, OperatingPoint, force_above_preload, force_gap
from ._geometry import VehicleBody
from ._nonlinear_vehicle import LOAD_NAMES, input_segments

SAMPLED_CAR_UNITS = {"gap_error": "m", "coil": "A", "sc": "A", "coil_command": "A", "sc_ramp_rate": "A/s", "t": "s",
                     "min_gap": "m", "period": "s", "split": "s"}


@dataclass(frozen=True)
class AnalogCar:
    """The analog side of the car (SI): x' = A x + B_u u + B_w w + B_f f; measurements Cm x + Dm_u u + Dm_w w + Dm_f f.

    States (q, q', coil_1..n if the coil lags, (gap, velocity, acceleration) sensor of module 1..n if filtered);
    u = (coil_command_1..n, sc_command_1..n) as applied (after the hold and the delay); w = (Fz, Fy, g_1..g_n);
    f = extra force along each magnet's axis (the nonlinear magnets' departure from their linearization).
    Measurements (gap_1, velocity_1, acceleration_1, gap_2, ...), gap = g - x along the axis (the gap error).
    Outputs (gap_error_1..n, coil_1..n (the coil's ampere-turns), sc_1..n).

    A normal-conducting magnet's car (``normal_conducting``): states (q, q', flux_1..n, sensors), u = each magnet's
    chopper command (its current command, or a voltage-driven chopper's voltage), outputs :attr:`output_names` of each
    magnet in turn: gap error, the current's swing (ampere-turns), the voltage, the flux density, the current's rate.
    """

    A: np.ndarray
    B_u: np.ndarray
    B_w: np.ndarray
    B_f: np.ndarray
    Cm: np.ndarray
    Dm_u: np.ndarray
    Dm_w: np.ndarray
    Dm_f: np.ndarray
    Co: np.ndarray
    Do_u: np.ndarray
    Do_w: np.ndarray
    J: np.ndarray  # (n, n_dof) axis rows
    magnet: np.ndarray  # (n, 2): [Kz_i, KIc_i] of each module
    coil_lag: bool
    state_names: tuple[str, ...]
    nominal_gaps: np.ndarray  # (n,) each module's z0
    shares: np.ndarray  # (n,) each module's share of the loop, over 1/n_lifting (body.current_shares)
    n_lifting: int  # the modules that carry the weight: the loop is their sum
    normal_conducting: bool = False

    @property
    def output_names(self) -> tuple[str, ...]:
        """The output blocks, n rows each."""
        return (("gap_error", "coil", "voltage", "flux_density", "current_rate") if self.normal_conducting
                else ("gap_error", "coil", "sc"))

    @property
    def n_modules(self) -> int:
        return self.J.shape[0]

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    def coil(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        n, nd = self.n_modules, self.J.shape[1]
        return x[2 * nd:2 * nd + n] if self.coil_lag else u[:n]


def analog_car(structure: LoopStructure, loop, body: VehicleBody, coil=None) -> AnalogCar:
    """The analog car of ``body`` with the loop's coil lag and sensor filters (``loop`` = (coil time constant,
    sensor bandwidth [rad/s], delay); the delay is applied by the sampling, exactly). A normal-conducting magnet's
    ``loop`` goes on with its (wc, R/N, L0/N, B0/I0) and ``coil`` is its
    :class:`~maglev_opt.schema.magnet.NormalConductingCoil`: each magnet's linearized circuit phi' = wc (Ic - dI), as the
    module loop's (:func:`~maglev_opt.model.sampled.analog_plant_function`) and the linear car's (``LinearCoils``)."""
    J = np.asarray(body.geometry.axis_rows, dtype=float)
    n, nd = J.shape
    tau, w_s = float(loop[0]), float(loop[1])
    Kz, KIc = (np.asarray(body.magnets, dtype=float)[:, [k]] for k in (0, 1))  # columns: one row per magnet
    M_inv = np.linalg.inv(np.asarray(body.mass_matrix, dtype=float))
    electrical = structure.normal_conducting
    nc = n if structure.coil_lag or electrical else 0
    ns = 3 * n if structure.sensor_filter else 0
    N = 2 * nd + nc + ns
    nu, nw = (n if electrical else 2 * n), len(LOAD_NAMES) + n
    # One linear map per signal on the stacked v = (x, u, w, f).
    cols = np.cumsum([0, N, nu, nw, n])
    X, U, Wi, F = (slice(cols[i], cols[i + 1]) for i in range(4))
    dim = cols[-1]

    def sel(block: slice, rows) -> np.ndarray:
        out = np.zeros((len(rows) if not isinstance(rows, slice) else rows.stop - rows.start, dim))
        idx = range(rows.start, rows.stop) if isinstance(rows, slice) else rows
        for r, i in enumerate(idx):
            out[r, block.start + i] = 1.0
        return out

    q, dq = sel(X, slice(0, nd)), sel(X, slice(nd, 2 * nd))
    loads, g, f = sel(Wi, slice(0, len(LOAD_NAMES))), sel(Wi, slice(len(LOAD_NAMES), nw)), sel(F, slice(0, n))
    if electrical:
        w_c, r_turn, l_turn, b_turn = (float(v) for v in loop[3:7])
        # a voltage-driven chopper's command is its voltage R Ic (model.sampled.sampled_loop scales the module loop alike)
        per_volt = 1.0 if coil.current_loop else coil.turns / coil.resistance
        flux = sel(X, slice(2 * nd, 2 * nd + n))
        current = flux - Kz / KIc * (J @ q - g)
        flux_rate = w_c * (per_volt * sel(U, slice(0, n)) - current)
        force = Kz * (J @ q - g) + KIc * current + f
    else:
        coil = sel(X, slice(2 * nd, 2 * nd + n)) if structure.coil_lag else sel(U, slice(0, n))
        sc = sel(U, slice(n, 2 * n))
        force = Kz * (J @ q - g) + KIc * (coil + sc) + f  # along each magnet axis
    generalized = (np.asarray(body.load_rows, float) @ loads - np.asarray(body.passive_stiffness, float) @ q
                   + np.asarray(body.passive_rail, float) @ g - np.asarray(body.passive_damping, float) @ dq + J.T @ force)
    ddq = M_inv @ generalized
    raw = np.empty((3 * n, dim))
    raw[0::3], raw[1::3], raw[2::3] = g - J @ q, J @ dq, J @ ddq
    rates = [dq, ddq]
    if electrical:
        rates.append(flux_rate)
    elif structure.coil_lag:
        rates.append((sel(U, slice(0, n)) - coil) / tau)
    measured = raw
    if structure.sensor_filter:
        sensors = sel(X, slice(2 * nd + nc, N))
        rates.append(w_s * (raw - sensors))
        measured = sensors
    xdot = np.vstack(rates)
    if electrical:
        out = np.vstack([g - J @ q, current, r_turn * current + l_turn * flux_rate, b_turn * flux, flux_rate])
    else:
        out = np.vstack([g - J @ q, coil, sc])
    state = "flux" if electrical else "coil"
    names = (body.dof_names + tuple(f"d{d}" for d in body.dof_names) + tuple(f"{state}_{i + 1}" for i in range(nc))
             + tuple(f"{s}_sensor_{i + 1}" for i in range(ns // 3) for s in ("gap", "velocity", "acceleration")))
    return AnalogCar(xdot[:, X], xdot[:, U], xdot[:, Wi], xdot[:, F], measured[:, X], measured[:, U], measured[:, Wi], measured[:, F],
                     out[:, X], out[:, U], out[:, Wi], J, np.asarray(body.magnets, dtype=float), structure.coil_lag, names,
                     np.array([m.gap for m in body.layout.magnets], dtype=float), np.asarray(body.current_shares, dtype=float),
                     body.layout.n_lifting, electrical)


@dataclass(frozen=True)
class SampledCar:
    """The analog car at one sample rate: commands held, ``hold_lag`` whole samples late, the period split at ``split``."""

    car: AnalogCar
    period: float
    hold_lag: int  # computation delay + whole samples of the transport delay
    split: float  # the transport delay's fraction of a sample [s]
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def propagator(self, h: float) -> np.ndarray:
        """The first n rows of expm(M h) for the augmented (x, u, w, f, s_w, s_f) (cached per length)."""
        key = float(h)
        E = self._cache.get(key)
        if E is None:
            c = self.car
            n, nu, nw, nf = c.n_states, c.B_u.shape[1], c.B_w.shape[1], c.B_f.shape[1]
            dim = n + nu + 2 * (nw + nf)
            M = np.zeros((dim, dim))
            M[:n, :n], M[:n, n:n + nu] = c.A, c.B_u
            o = n + nu
            M[:n, o:o + nw], M[:n, o + nw:o + nw + nf] = c.B_w, c.B_f
            M[o:o + nw + nf, o + nw + nf:] = np.eye(nw + nf)
            E = expm_balanced(M * h)[:n]
            self._cache[key] = E
        return E

    def force_slope_columns(self, h: float) -> np.ndarray:
        """The columns of :meth:`propagator` ``(h)`` that the force correction's slope multiplies (its last ones; cached)."""
        key = ("force slope", float(h))
        E = self._cache.get(key)
        if E is None:
            E = self._cache[key] = np.ascontiguousarray(self.propagator(h)[:, -self.car.B_f.shape[1]:])
        return E


def sampled_car(structure: LoopStructure, loop, body: VehicleBody, sample_rate_hz: float, computation_delay: int,
                coil=None) -> SampledCar:
    """The car of :func:`analog_car` sampled at ``sample_rate_hz``; the transport delay ``loop[2]`` split as
    :func:`~maglev_opt.model.sampled.sampled_loop` splits it (whole samples plus a fraction). ``coil``: a
    normal-conducting magnet's (:func:`analog_car`)."""
    T = 1.0 / sample_rate_hz
    delay = float(loop[2]) if structure.pade_order else 0.0
    whole = int(math.floor(delay / T + 1e-12))
    split = delay - whole * T
    if split < 1e-12 * T:
        split = 0.0
    return SampledCar(analog_car(structure, loop, body, coil), T, computation_delay + whole, split)


@dataclass(frozen=True)
class SampledCarResponse:
    """One scenario of the sampled-data car (SI; per-module arrays (len(t), n)): the signals at the samples t_k^-,
    the commands the law computed at t_k, and each module's largest gap error and coil current over the samples and
    every breakpoint inside a period (an arriving step jumps the gap error there)."""

    scenario: str
    t: np.ndarray
    x: np.ndarray  # analog state at t_k
    gap_error: np.ndarray  # at t_k (right-continuous input)
    coil: np.ndarray  # the coil's ampere-turns at t_k (a normal-conducting magnet's current swing)
    sc: np.ndarray  # the superconducting ampere-turns applied at t_k^- (a normal-conducting magnet's voltage)
    coil_command: np.ndarray  # computed at t_k (after the law's saturation): the law's first command (a chopper's held one)
    sc_command: np.ndarray  # the law's second command
    peak_gap_error: np.ndarray  # (n,) over the samples and the breakpoints
    peak_coil: np.ndarray  # (n,)
    nonlinear: bool
    nominal_gap: np.ndarray | None = None  # (n,) each module's z0 (nonlinear runs)
    contact_time: float | None = None  # nonlinear: a module's gap fell to CONTACT x nominal (the run stops there)
    failed_module: int | None = None
    # every output block's peak (n,) over the samples and the breakpoints, by AnalogCar.output_names
    peaks: dict = field(default_factory=dict)

    def sc_ramp_rate(self, period: float) -> np.ndarray:
        """(n,) each module's largest |increment of the held superconducting command| over one period, / period."""
        return np.max(np.abs(np.diff(self.sc_command, axis=0)), axis=0) / period if len(self.t) > 1 else np.zeros(self.sc.shape[1])

    @property
    def min_gap(self) -> np.ndarray | None:
        return None if self.nominal_gap is None else self.nominal_gap + np.min(self.gap_error, axis=0)


def _pieces(segments, t0: float, t1: float, split_at: float | None):
    """[(a, b, w(a+), slope, late)] covering [t0, t1): cut at the segments' knots and at the delay's split."""
    cuts = {t0, t1}
    for s0, s1, _, _ in segments:
        for b in (s0, s1):
            if t0 < b < t1:
                cuts.add(b)
    if split_at is not None and t0 < split_at < t1:
        cuts.add(split_at)
    cuts = sorted(cuts)
    out = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        w, s = _input_right(segments, a)
        out.append((a, b, w, s, split_at is None or a >= split_at))
    return out


def _input_right(segments, t: float):
    """(w(t+), slope) of the piecewise-linear inputs."""
    for s0, s1, u0, du in segments:
        if s0 <= t < s1:
            return u0 + (t - s0) * du, du
    s0, s1, u0, du = segments[-1]
    return u0 + (s1 - s0) * du, np.zeros_like(du)


def _input_left(segments, t: float):
    """w(t-) (zero before the first segment: the car starts at rest)."""
    if t <= segments[0][0]:
        return np.zeros_like(segments[0][2])
    for s0, s1, u0, du in segments:
        if s0 < t <= s1:
            return u0 + (t - s0) * du
    s0, s1, u0, du = segments[-1]
    return u0 + (s1 - s0) * du


class _Magnets:
    """The nonlinear magnets' departure from the linearization, per module: F_m (r^2 - 1) - (Kz (x - g) + KIc I)."""

    def __init__(self, car: AnalogCar, plant: OperatingPoint):
        self.car = car
        self.z0, self.I0 = car.nominal_gaps, float(plant.ampere_turns)
        # K_i = F_i z0_i^2 / I0^2: the preload cancels at the equilibrium, as _nonlinear_vehicle
        self.F_m = float(plant.force) / car.n_lifting * car.shares
        self._J, self._nd = car.J, car.J.shape[1]
        # correction() runs dozens of times a sample: compiled for this car's numbers and evaluated on owned buffers
        # (numpy's small-array calls cost 25 us an evaluation, 23 s of the worksheet's 4 kHz export; this, 3 us)
        nd, n = self._nd, car.n_modules
        x, u, w = ca.SX.sym("x", car.n_states), ca.SX.sym("u", 2 * n), ca.SX.sym("w", len(LOAD_NAMES) + n)
        J, z0, Kz, KIc = (ca.DM(np.asarray(a, dtype=float)) for a in (car.J, self.z0, car.magnet[:, 0], car.magnet[:, 1]))
        d = ca.mtimes(J, x[:nd]) - w[len(LOAD_NAMES):]
        Ic = (x[2 * nd:2 * nd + n] if car.coil_lag else u[:n]) + u[n:]  # AnalogCar.coil
        gap = force_gap(z0 - d, z0, ca.fmax)
        departure = force_above_preload(ca.DM(self.F_m), (self.I0 + Ic) / self.I0, z0 / gap) - (Kz * d + KIc * Ic)
        self._correction = BufferedFunction(ca.Function("magnet_correction", [x, u, w], [departure]))

    def gaps(self, x, w):
        return self.z0 + w[len(LOAD_NAMES):] - self._J @ x[:self._nd]

    def correction(self, x, u, w):
        return self._correction(x, u, w)[0]


def simulate_sampled_car(sc: SampledCar, step, scenario, *, controller_states: int, plant: OperatingPoint | None = None,
                         substeps: int = 8, horizon: float | None = None) -> SampledCarResponse:
    """The hybrid car from rest: at every t_k measure (t_k^-), step the law, hold, advance exactly to t_{k+1}.

    Parameters
    ----------
    sc
        The sampled car (:func:`sampled_car`).
    step
        ``step(state, gaps, velocities, accelerations) -> (state_next, coil_commands, sc_commands)``
        (:meth:`VehicleLaw.step <maglev_opt.model.sampled.VehicleLaw.step>`, or the compiled C wrapped so).
    controller_states
        Size of the law's state (one integrator per loop of the law).
    scenario
        A piecewise-linear :class:`~maglev_opt.analysis.responses.Scenario` with inputs (Fz, Fy, g1..gn), or a
        :class:`~maglev_opt.vehicle.GuidewaySteps`.
    plant
        The operating point: the nonlinear magnets K_m I^2 / gap^2 (each module 1/n of it); ``None``: linearized (a
        normal-conducting magnet's car is linearized only: its circuit's nonlinear form is the vehicle stage's).
    substeps
        Nonlinear only: sub-pieces of every piece for the force correction's trapezoidal rule (second order: on the
        closed form's saturating passing step at 4 kHz, 8 sub-pieces are within 7e-6 of DOP853 at rtol 1e-12, relative
        to each signal's peak, 4 within 2.8e-5; tests/test_export_car.py).
    horizon
        Last sample time (default: the scenario's).
    """
    car = sc.car
    n, T, lag = car.n_modules, sc.period, sc.hold_lag
    segments = input_segments(scenario, n)
    horizon = segments[-1][1] if horizon is None else horizon
    N = int(math.floor(horizon / T + 1e-9))
    if plant is not None and car.normal_conducting:
        raise ValueError("the sampled car's nonlinear magnets are the hybrid's: a normal-conducting car flies linearized")
    magnets = _Magnets(car, plant) if plant is not None else None
    x = np.zeros(car.n_states)
    zero_f = np.zeros(n)
    nu = car.B_u.shape[1]  # the held commands: coil and superconducting (2 n), or each chopper's (n)
    buffer = [np.zeros(nu) for _ in range(lag + 1)]  # buffer[i] = c_{k-1-i}
    ts = T * np.arange(N + 1)
    xs, gaps, coils, scs = np.empty((N + 1, car.n_states)), np.empty((N + 1, n)), np.empty((N + 1, n)), np.empty((N + 1, n))
    ccmd, scmd = np.empty((N + 1, n)), np.empty((N + 1, n))
    peak = np.zeros(car.Co.shape[0])
    state = np.zeros(controller_states)
    contact = failed = None

    def observe(x, u, w):
        y = car.Co @ x + car.Do_u @ u + car.Do_w @ w
        np.maximum(peak, np.abs(y), out=peak)
        return y

    def peaks():
        return {name: peak[i * n:(i + 1) * n].copy() for i, name in enumerate(car.output_names)}

    for k in range(N + 1):
        t = ts[k]
        held = buffer[-1]
        w_left = _input_left(segments, t)
        f_left = magnets.correction(x, held, w_left) if magnets is not None else zero_f
        meas = car.Cm @ x + car.Dm_u @ held + car.Dm_w @ w_left + car.Dm_f @ f_left
        y = observe(x, held, _input_right(segments, t)[0])
        xs[k], gaps[k], coils[k], scs[k] = x, y[:n], y[n:2 * n], y[2 * n:3 * n]
        state_next, first, second = step(state, meas[0::3], meas[1::3], meas[2::3])
        ccmd[k], scmd[k] = first, second
        c = np.concatenate([np.asarray(first, dtype=float), np.asarray(second, dtype=float)])[:nu]
        if k == N:
            break
        late = c if lag == 0 else buffer[lag - 1]
        for a, b, w0, s, is_late in _pieces(segments, t, t + T, t + sc.split if sc.split > 0 else None):
            u = late if is_late else held
            if car.normal_conducting:  # the voltage and the current's rate jump with the held command: their right limit
                observe(x, u, w0)
            if magnets is None:
                x = sc.propagator(b - a) @ np.concatenate([x, u, w0, zero_f, s, zero_f])
            else:
                x, hit = _magnet_piece(sc, magnets, x, u, w0, s, b - a, substeps)
                if hit is not None:
                    contact, failed = float(a + hit[0]), hit[1]
            if contact is not None:
                break
            observe(x, u, _input_right(segments, b)[0])  # the right limit: a step arriving at b is under the module
        if contact is not None:
            end = k + 1
            p = peaks()
            return SampledCarResponse(scenario.name, ts[:end], xs[:end], gaps[:end], coils[:end], scs[:end], ccmd[:end], scmd[:end],
                                      p["gap_error"], p["coil"], True, magnets.z0, contact, failed, p)
        buffer = [c] + buffer[:-1]
        state = np.asarray(state_next, dtype=float)
    p = peaks()
    return SampledCarResponse(scenario.name, ts, xs, gaps, coils, scs, ccmd, scmd, p["gap_error"], p["coil"], magnets is not None,
                              None if magnets is None else magnets.z0, peaks=p)


def _magnet_piece(sc: SampledCar, magnets: _Magnets, x: np.ndarray, u: np.ndarray, w0: np.ndarray, s: np.ndarray, length: float,
                  substeps: int):
    """One piece of the nonlinear car (command ``u`` held, inputs w0 + s tau): ``substeps`` sub-pieces of the exponential
    trapezoidal rule. Returns (x at the piece's end, None), or (x, (time into the piece, module)) when a module's gap
    reaches CONTACT x its nominal gap at the end of a sub-piece (the run stops there).

    Each sub-piece: the predictor x1 = E [x, u, w, f0, s, 0] (the force correction f0 held), then twice the corrector
    with f linear from f0 to f(x1): E [x, u, w, f0, s, (f1 - f0) / h], which is the predictor plus the force slope's
    columns of E times (f1 - f0) / h (E is linear in the slope: one small product instead of the whole again).
    """
    h = length / substeps
    E, E_slope = sc.propagator(h), sc.force_slope_columns(h)
    zero_f = np.zeros(E_slope.shape[1])
    threshold = CONTACT * magnets.z0  # each module at its own nominal gap
    ramp = bool(s.any())  # held inputs (a step, a constant load): w0 + 0 tau is w0, bit for bit
    wj = w_end = w0
    for j in range(substeps):
        if ramp:
            wj = w0 + s * (j * h)
            w_end = wj + s * h
        f0 = magnets.correction(x, u, wj)
        predicted = E @ np.concatenate([x, u, wj, f0, s, zero_f])
        x1 = predicted
        for _ in range(2):
            x1 = predicted + E_slope @ ((magnets.correction(x1, u, w_end) - f0) / h)
        x = x1
        gap_now = magnets.gaps(x, w_end)
        if (gap_now <= threshold).any():
            return x, ((j + 1) * h, int(np.argmin(gap_now - threshold)) + 1)
    return x, None
