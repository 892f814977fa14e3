"""The one description of the levitation loop: a CasADi Function symbolic in gains, plant and loop dynamics.

Every consumer (closed-form evaluation, the NLP tuner, the LMI certificates,
the sweeps and the vehicle model) gets its matrices from here.

The loop (worksheet section 2, x toward the rail, g the rail position):

    e   = g - x - Kv v - Ka a              filtered gap error (measured: gap and acceleration)
    e_c = delay(sensor(e))                 what the controller sees (identity for an ideal loop)
    Ic  = coil(Kf e_c) + Kf x3,  x3' = Ki e_c   control coil + superconducting integrator
    m a = Kz (x - g) + KIc Ic + Fd         force balance (stiffness on the gap: slip 2 corrected)

With an ideal loop ``a`` appears on both sides (an algebraic loop); it is
solved symbolically here rather than by hand, so the same code covers loops
with and without coil lag, sensor filter and delay.

A normal-conducting magnet (``LoopStructure.magnet = "normal_conducting"``) has no superconducting coil: the PI's
integrator x3 is the controller's own state, and the magnet's whole current I is an electrical state behind the
chopper's voltage. With the flux linkage L(z) I and L(z) = L0 z0 / z, the circuit L(z) dI/dt = V - R I - I L'(z) dz/dt
linearized about (z0, I0) is L0 d(I - c dz)/dt = dV - R dI with c = I0 / z0 = Kz / KIc, so its state is the
flux-like phi = dI - c (g - x) (phi is the flux density's deviation over B0 / I0); the inner current loop
dV = R dI + L0 wc (Ic - dI) gives phi' = wc (Ic - dI), Ic = Kf e_c + Kf x3 the outer loop's command. Without an inner
loop (the chopper's voltage R Ic) wc is the coil's own R / L0. At constant flux the magnet has no stiffness:
Kz (x - g) + KIc dI = KIc phi. As wc grows, dI -> Ic and the loop is the hybrid's with an ideal coil.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cache

import casadi as ca
import numpy as np

GAIN_NAMES = ("Ka", "Kv", "Ki", "Kf")
PLANT_NAMES = ("m", "Kz", "KIc")
LOOP_NAMES = ("coil_time_constant", "sensor_bandwidth", "delay")
INPUT_NAMES = ("Fd", "g")
OUTPUT_NAMES = ("gap_error", "coil_ampere_turns", "sc_ampere_turns", "acceleration", "sc_ramp_rate")
#: The normal-conducting loop's further parameters, after LOOP_NAMES: the current's bandwidth wc [rad/s], the coil's
#: resistance and inductance per turn (R / N [ohm], L0 / N [H]: the voltage per ampere-turn) and B0 / I0 [T/A].
MAGNET_LOOP_NAMES = ("current_bandwidth", "resistance_per_turn", "inductance_per_turn", "flux_density_per_ampere_turn")
#: The normal-conducting loop's outputs: OUTPUT_NAMES (the coil's ampere-turns are the magnet's whole current's
#: deviation, sc_ampere_turns the integrator's share of the command, sc_ramp_rate its rate), then the chopper's voltage
#: deviation, the flux density's deviation and the current's rate the voltage drives, (dV - R dI) / L0 = phi'.
NORMAL_CONDUCTING_OUTPUT_NAMES = OUTPUT_NAMES + ("voltage", "flux_density", "current_rate")
#: SI unit of each output per unit of each input, for the units map of machine outputs.
OUTPUT_UNITS = {"gap_error": "m", "coil_ampere_turns": "A", "sc_ampere_turns": "A", "acceleration": "m/s^2",
                "sc_ramp_rate": "A/s", "voltage": "V", "flux_density": "T", "current_rate": "A/s"}
MAGNET_KINDS = ("hybrid", "normal_conducting")


@dataclass(frozen=True)
class LoopStructure:
    """Which dynamics the loop contains; each distinct structure is one cached CasADi Function.

    ``stiffness_on_gap`` and ``disturbance_over_D`` are the physics-mode corrections
    of worksheet slips 2 and 1; worksheet mode turns both off and has no loop dynamics.
    """

    coil_lag: bool = False
    sensor_filter: bool = False
    pade_order: int = 0
    # The delay as a cascade of this many Pade approximants of delay/sections: more sections converge
    # to the exact delay (the independent check refines with it); 1 is the problem's model.
    pade_sections: int = 1
    # The Pade approximant's realization: "companion" (the problem's model: its numbers and certificates as they were)
    # or "modal" (first- and second-order all-pass sections, :func:`pade_modal_state_space`), which stays accurate at
    # high order; cascades of several sections are always modal.
    pade_realization: str = "companion"
    stiffness_on_gap: bool = True
    disturbance_over_D: bool = True
    #: "hybrid" (the worksheet's superconducting integrator beside a control coil) or "normal_conducting" (the whole
    #: current an electrical state on a chopper, the integrator in the controller; the module docstring's equations).
    magnet: str = "hybrid"

    def __post_init__(self):
        if not self.disturbance_over_D and (self.coil_lag or self.sensor_filter or self.pade_order):
            raise ValueError("the worksheet's Fd/m slip is defined only for the ideal loop")
        if self.pade_realization not in ("companion", "modal"):
            raise ValueError(f"pade_realization must be 'companion' or 'modal', not {self.pade_realization!r}")
        if self.magnet not in MAGNET_KINDS:
            raise ValueError(f"magnet must be one of {MAGNET_KINDS}, not {self.magnet!r}")
        if self.normal_conducting and (self.coil_lag or not self.stiffness_on_gap or not self.disturbance_over_D):
            raise ValueError("a normal-conducting loop has its coil's own electrical state (no coil lag) and the physics "
                             "mode's corrections")

    @property
    def normal_conducting(self) -> bool:
        return self.magnet == "normal_conducting"

    @property
    def controller(self) -> LoopStructure:
        """The structure whose loop, on a unit mass with no magnet, is this loop's controller (the car's channels): the
        loop itself, or for a normal-conducting magnet the hybrid's with an ideal coil (the same gap, velocity,
        acceleration and integral law, Ic = Kf e_c + Kf x3; the magnet's current is the car's electrical state)."""
        return replace(self, magnet="hybrid") if self.normal_conducting else self

    @property
    def loop_names(self) -> tuple[str, ...]:
        """The names of the Function's ``loop`` input, in order."""
        return LOOP_NAMES + (MAGNET_LOOP_NAMES if self.normal_conducting else ())

    @property
    def n_loop(self) -> int:
        return len(self.loop_names)

    @property
    def output_names(self) -> tuple[str, ...]:
        """The closed loop's outputs (:func:`closed_loop_function`)."""
        return NORMAL_CONDUCTING_OUTPUT_NAMES if self.normal_conducting else OUTPUT_NAMES

    @property
    def peak_outputs(self) -> tuple[str, ...]:
        """The outputs the time limits read (:func:`peak_loop_function`), in its order."""
        return NORMAL_CONDUCTING_PEAK_OUTPUTS if self.normal_conducting else PEAK_OUTPUTS

    @property
    def state_names(self) -> tuple[str, ...]:
        names = ["x", "v", "x3"]
        if self.normal_conducting:
            names.append("flux")
        if self.coil_lag:
            names.append("coil")
        if self.sensor_filter:
            names.append("sensor")
        names += [f"pade{k}" if self.pade_sections == 1 else f"pade{j}_{k}"
                  for j in range(self.pade_sections) for k in range(self.pade_order)]
        return tuple(names)

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @classmethod
    def worksheet(cls) -> LoopStructure:
        return cls(stiffness_on_gap=False, disturbance_over_D=False)

    @classmethod
    def physics(cls, coil_time_constant: float = 0.0, sensor_bandwidth: float = 0.0, delay: float = 0.0, pade_order: int = 2) -> LoopStructure:
        return cls(coil_lag=coil_time_constant > 0, sensor_filter=sensor_bandwidth > 0, pade_order=pade_order if delay > 0 else 0)


def pade_state_space(delay: ca.SX, order: int) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """State-space (controllable canonical form) of the order-n Pade approximant of exp(-s T), symbolic in T."""
    c = [math.factorial(2 * order - k) * math.factorial(order) / (math.factorial(2 * order) * math.factorial(k) * math.factorial(order - k)) for k in range(order + 1)]
    lead = c[order] * delay**order
    den = [c[k] * delay**k / lead for k in range(order)]  # monic denominator, low powers first
    num = [c[k] * (-delay) ** k / lead for k in range(order + 1)]
    d0 = num[order]  # (-1)^order: the all-pass's feedthrough
    A = ca.SX.zeros(order, order)
    for k in range(order - 1):
        A[k, k + 1] = 1
    for k in range(order):
        A[order - 1, k] = -den[k]
    B = ca.SX.zeros(order, 1)
    B[order - 1] = 1
    C = ca.SX.zeros(1, order)
    for k in range(order):
        C[0, k] = num[k] - d0 * den[k]
    return A, B, C, ca.SX(d0)


def pade_modal_state_space(delay: ca.SX, order: int) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """The same Pade approximant of exp(-s T) as :func:`pade_state_space`, as a chain of first- and
    second-order all-pass sections in modal (rotation) coordinates.

    The companion form's coefficients span (1/T)^order; for order 6 in a cascade the simulated peaks
    lost digits (measured: a descent ramp-rate peak 3 % off). Each section here is
    (s^2 - 2a s + r^2) / (s^2 + 2a s + r^2) = 1 - 4a s / ((s + a)^2 + b^2), A = [[-a, b], [-b, -a]]
    (a normal matrix), or (a - s) / (a + s) for a real pole; the poles are the fixed roots of the
    normalised Pade denominator divided by T.
    """
    c = [math.factorial(2 * order - k) * math.factorial(order) / (math.factorial(2 * order) * math.factorial(k) * math.factorial(order - k)) for k in range(order + 1)]
    roots = np.roots(c[::-1])  # of sum c_k z^k, z = s T
    pairs = sorted((z for z in roots if z.imag > 1e-12), key=lambda z: z.imag)
    real = [z.real for z in roots if abs(z.imag) <= 1e-12]
    blocks = []  # (A, B, C, D) per section
    for z in pairs:
        a, b = -z.real / delay, z.imag / delay
        A = ca.vertcat(ca.horzcat(-a, b), ca.horzcat(-b, -a))
        # u -> x1 = (s + a)/Q, x2 = -b/Q with Q = (s + a)^2 + b^2, so s/Q = x1 + (a/b) x2.
        blocks.append((A, ca.vertcat(1, 0), -4 * a * ca.horzcat(1, a / b), ca.SX(1)))
    for z in real:
        a = -z / delay
        blocks.append((ca.reshape(-a, 1, 1), ca.SX(1), ca.reshape(2 * a, 1, 1), ca.SX(-1)))
    # Series connection: x_k' = A_k x_k + B_k (C_{k-1} x_{k-1} + D_{k-1} u_{k-1}), y = C_last x + D_last u_last.
    n = order
    A, B, C, D = ca.SX.zeros(n, n), ca.SX.zeros(n, 1), ca.SX.zeros(1, n), ca.SX(1)
    row = 0
    for Ak, Bk, Ck, Dk in blocks:
        k = Ak.shape[0]
        A[row:row + k, row:row + k] = Ak
        A[row:row + k, :row] = ca.mtimes(Bk, C[:, :row])  # the previous sections' output C x (+ D u below)
        B[row:row + k, :] = Bk * D
        C[:, :row] = Dk * C[:, :row]
        C[:, row:row + k] = Ck
        D = Dk * D
        row += k
    return A, B, C, D


def _loop_equations(structure: LoopStructure, broken: bool, peak: bool = False):
    """Symbols and equations shared by the closed loop and the loop broken at the magnet's ampere-turns."""
    gains = ca.SX.sym("gains", 4)
    plant = ca.SX.sym("plant", 3)
    loop = ca.SX.sym("loop", structure.n_loop)
    Ka, Kv, Ki, Kf = (gains[i] for i in range(4))
    m, Kz, KIc = (plant[i] for i in range(3))
    tau, w_sensor, delay = (loop[i] for i in range(3))

    X = ca.SX.sym("X", structure.n_states)
    U = ca.SX.sym("U", 3 if broken else 2)  # Fd, g (and the injected ampere-turns when broken)
    W = ca.SX.sym("W", 2)  # algebraic: acceleration a, filtered gap error e
    x, v, x3 = X[0], X[1], X[2]
    Fd, g = U[0], U[1]
    a, e = W[0], W[1]

    rates = [v, a]
    idx = 3
    nc = structure.normal_conducting
    flux = X[idx] if nc else None
    idx += nc
    coil = X[idx] if structure.coil_lag else None
    idx += structure.coil_lag
    signal = e
    sensor_rate = None
    if structure.sensor_filter:
        sensor_rate = w_sensor * (e - X[idx])
        signal = X[idx]
        idx += 1
    pade_rates = []
    delay_input = signal  # what enters the delay: e_c(t) = delay_input(t - T) with the exact delay
    if structure.pade_order:
        # The problem's model keeps the companion form (its numbers, certificates included, unchanged);
        # refinement cascades use the modal form, which stays accurate there.
        modal = structure.pade_sections > 1 or structure.pade_realization == "modal"
        form = pade_modal_state_space if modal else pade_state_space
        Ap, Bp, Cp, Dp = form(delay / structure.pade_sections, structure.pade_order)
        for _ in range(structure.pade_sections):
            p = X[idx: idx + structure.pade_order]
            idx += structure.pade_order
            pade_rates.append(ca.mtimes(Ap, p) + Bp * signal)
            signal = ca.mtimes(Cp, p) + Dp * signal
    e_c = signal

    command = Kf * e_c
    sc_ampere_turns = Kf * x3
    if nc:
        w_c, r_turn, l_turn, b_turn = (loop[i] for i in range(3, 7))
        controller_ampere_turns = command + sc_ampere_turns  # the inner current loop's command Ic
        current_command = U[2] if broken else controller_ampere_turns
        # The whole current's deviation from the flux state (c = I0 / z0 = Kz / KIc: the back-EMF of the gap's motion).
        magnet_ampere_turns = flux + Kz / KIc * (g - x)
        flux_rate = w_c * (current_command - magnet_ampere_turns)
        coil_ampere_turns = magnet_ampere_turns
    else:
        coil_ampere_turns = coil if structure.coil_lag else command
        controller_ampere_turns = coil_ampere_turns + sc_ampere_turns
        magnet_ampere_turns = U[2] if broken else controller_ampere_turns

    spring = Kz * (x - g) if structure.stiffness_on_gap else Kz * x
    # Slip 1: the worksheet's eq. 17 divides Fd by m although the algebraic loop
    # divides everything else by D = m + Kf KIc Ka. Scaling Fd by D/m reproduces it.
    disturbance = Fd if structure.disturbance_over_D else Fd * (m + Kf * KIc * Ka) / m
    residual = ca.vertcat(
        m * a - (spring + KIc * magnet_ampere_turns + disturbance),
        e - (g - x - Kv * v - Ka * a),
    )
    # The residual is linear in W: W = -J^-1 r(W = 0).
    J = ca.jacobian(residual, W)
    W_solved = -ca.solve(J, ca.substitute(residual, W, ca.SX.zeros(2)))

    rates.append(Ki * e_c)
    if nc:
        rates.append(flux_rate)
    if structure.coil_lag:
        rates.append((command - coil) / tau)
    if sensor_rate is not None:
        rates.append(sensor_rate)
    rates += pade_rates
    xdot = ca.substitute(ca.vertcat(*rates), W, W_solved)
    if nc and not broken:
        voltage = r_turn * magnet_ampere_turns + l_turn * flux_rate
        flux_density = b_turn * flux
        # Every output given where it is: the current and the flux are states (smooth in the delay model), the voltage
        # and the rate it drives carry the delayed command itself (through the proportional current loop) beside them;
        # their peaks are held to the accuracy the check measures against a higher delay order (peak_delayed).
        outputs = (ca.vertcat(g - x, magnet_ampere_turns, flux_rate, voltage, flux_density) if peak else
                   ca.vertcat(g - x, magnet_ampere_turns, sc_ampere_turns, a, Kf * Ki * e_c, voltage, flux_density, flux_rate))
    elif broken:
        outputs = ca.vertcat(controller_ampere_turns)
    elif peak:
        # The limited outputs, each either smooth in the delay model (the gap; a lagged coil) or the delayed signal
        # itself times gains (the ramp rate Kf Ki e_c; an ideal coil's Kf e_c). The latter are given before the delay:
        # with the exact delay they are that signal T later, and a Pade model is accurate upstream of its all-pass,
        # not at its output, where it rings at the delayed signal's kinks (PEAK_SHIFTED says which).
        coil_peak = coil_ampere_turns if structure.coil_lag else Kf * delay_input
        outputs = ca.vertcat(g - x, coil_peak, Kf * Ki * delay_input)
    else:
        # The superconducting current's ramp rate d(Kf x3)/dt = Kf Ki e_c (its physical limit: AC loss, quench).
        outputs = ca.vertcat(g - x, coil_ampere_turns, sc_ampere_turns, a, Kf * Ki * e_c)
    outputs = ca.substitute(outputs, W, W_solved)
    mats = [ca.jacobian(xdot, X), ca.jacobian(xdot, U), ca.jacobian(outputs, X), ca.jacobian(outputs, U)]
    # The loop is linear, so the Jacobians do not depend on X and U; drop them from the graph.
    mats = [ca.substitute(M, ca.vertcat(X, U), ca.SX.zeros(X.numel() + U.numel())) for M in mats]
    return [gains, plant, loop], mats


@cache
def closed_loop_function(structure: LoopStructure) -> ca.Function:
    """CasADi Function ``closed_loop(gains, plant, loop)`` -> (A, B, C, D).

    gains = [Ka, Kv, Ki, Kf], plant = [m, Kz, KIc],
    loop = [coil_time_constant, sensor_bandwidth, delay] (entries of absent dynamics are ignored), then, for a
    normal-conducting magnet, :data:`MAGNET_LOOP_NAMES`.
    Inputs (Fd, g); outputs ``structure.output_names``; all SI.
    """
    args, mats = _loop_equations(structure, broken=False)
    return ca.Function("closed_loop", args, mats, ["gains", "plant", "loop"], ["A", "B", "C", "D"])


@cache
def loop_gain_function(structure: LoopStructure) -> ca.Function:
    """The same loop broken at the magnet's ampere-turns: inputs (Fd, g, Ic_injected), output the controller's Ic.

    The loop gain is L(s) = -G(s) from Ic_injected to the controller's output;
    margins and sensitivity are measured at this point, the one physical actuator.
    """
    args, mats = _loop_equations(structure, broken=True)
    return ca.Function("loop_gain", args, mats, ["gains", "plant", "loop"], ["A", "B", "C", "D"])


#: The outputs the time limits read (gap error, control-coil ampere-turns, superconducting ramp rate), as
#: :func:`peak_loop_function` gives them.
PEAK_OUTPUTS = ("gap_error", "coil_ampere_turns", "sc_ramp_rate")
#: The normal-conducting loop's: the gap, the magnet's whole current, the rate the chopper drives, its voltage and the
#: flux density (deviations from the operating point).
NORMAL_CONDUCTING_PEAK_OUTPUTS = ("gap_error", "coil_ampere_turns", "current_rate", "voltage", "flux_density")


def peak_shifted(structure: LoopStructure) -> tuple[bool, ...]:
    """Per ``structure.peak_outputs``, whether :func:`peak_loop_function` gives it before the loop delay: the output at
    time t is that row at t - T (exact for the true delay e^{-sT}; zero before T, the loop starting from rest)."""
    delayed = structure.pade_order > 0
    if structure.normal_conducting:
        return (False,) * len(NORMAL_CONDUCTING_PEAK_OUTPUTS)
    return (False, delayed and not structure.coil_lag, delayed)


def peak_delayed(structure: LoopStructure) -> tuple[bool, ...]:
    """Per ``structure.peak_outputs``, whether the row carries the delayed signal itself (given before the delay and
    shifted, or beside smooth states: a normal-conducting loop's voltage and current rate), so that its peak is known to
    the delay model's "delayed" accuracy, not the smooth one's."""
    if structure.normal_conducting:
        delayed = structure.pade_order > 0
        return (False, False, delayed, delayed, False)
    return peak_shifted(structure)


@cache
def peak_loop_function(structure: LoopStructure) -> ca.Function:
    """CasADi Function ``peak_loop(gains, plant, loop)`` -> (A, B, C, D) of the closed loop with the outputs the time
    limits read (:data:`PEAK_OUTPUTS`), each given where the delay model is accurate (:func:`peak_shifted`)."""
    args, mats = _loop_equations(structure, broken=False, peak=True)
    return ca.Function("peak_loop", args, mats, ["gains", "plant", "loop"], ["A", "B", "C", "D"])


_KINDS = {"closed": "closed_loop_function", "peak": "peak_loop_function", "loop_gain": "loop_gain_function"}


@cache
def mapped_loop_function(kind: str, structure: LoopStructure, models: int) -> ca.Function:
    """``(gains, plants, loop)`` -> (A, B, C, D) of one loop function at ``models`` plants at once (``plants`` 3 x models),
    each matrix horizontally stacked over the models (:func:`stack`)."""
    base = globals()[_KINDS[kind]](structure)
    return base.map(models) if models > 1 else base


def _full(matrix) -> np.ndarray:
    return matrix.full() if hasattr(matrix, "full") else np.asarray(matrix, dtype=float)


def stack(matrix, models: int, rows: int, cols: int) -> np.ndarray:
    """The (models, rows, cols) array of a matrix that a mapped Function returned horizontally stacked."""
    return _full(matrix).reshape(rows, models, cols).transpose(1, 0, 2)


def stack_jacobian(matrix, models: int, rows: int, cols: int, parameters: int = 4) -> np.ndarray:
    """The (models, parameters, rows, cols) derivatives of a matrix from a mapped Jacobian (rows: the matrix's entries
    column-major; columns: the parameters, stacked over the models)."""
    J = _full(matrix).reshape(rows * cols, models, parameters).transpose(1, 2, 0)
    return J.reshape(models, parameters, cols, rows).transpose(0, 1, 3, 2)


def _derivative_expressions(kind: str, structure: LoopStructure, gains, plant, loop) -> list:
    base = globals()[_KINDS[kind]](structure)
    mats = [ca.densify(M) for M in base(gains, plant, loop)]
    return mats + [ca.densify(ca.jacobian(ca.vec(M), gains)) for M in mats]


@cache
def gain_derivatives_function(kind: str, structure: LoopStructure, models: int) -> ca.Function:
    """``(gains, plants, loop)`` -> (A, B, C, D, dA, dB, dC, dD) of one loop function at ``models`` plants at once.

    ``kind`` is "closed" (:func:`closed_loop_function`), "peak" (:func:`peak_loop_function`) or "loop_gain"
    (:func:`loop_gain_function`); ``plants`` is 3 x models (one [m, Kz, KIc] per column). Each matrix comes
    horizontally stacked over the models; its derivative dM (rows: the entries of M column-major, columns: the
    four gains, stacked over the models) is CasADi's exact Jacobian in the gains: the tuner's gradients.
    """
    return _one_per_output(kind, structure, models)


@cache
def _one_per_output(kind: str, structure: LoopStructure, models: int) -> ca.Function:
    gains, plant, loop = ca.SX.sym("gains", 4), ca.SX.sym("plant", 3), ca.SX.sym("loop", structure.n_loop)
    outs = _derivative_expressions(kind, structure, gains, plant, loop)
    one = ca.Function(f"{kind}_derivatives", [gains, plant, loop], outs, ["gains", "plant", "loop"],
                      ["A", "B", "C", "D", "dA", "dB", "dC", "dD"])
    return one.map(models) if models > 1 else one


@cache
def combined_derivatives_function(parts: tuple, models: int) -> ca.Function:
    """One Function for several loop functions' :func:`gain_derivatives_function` outputs at once: ``parts`` is a tuple
    of (kind, structure); the outputs are each part's eight, in order (one call instead of one per part)."""
    one = _combined_derivatives(parts)
    return one.map(models) if models > 1 else one


@cache
def _combined_derivatives(parts: tuple) -> ca.Function:
    # Built once per parts, mapped per batch size (the tuner's batches shrink as its starts settle).
    gains, plant, loop = ca.SX.sym("gains", 4), ca.SX.sym("plant", 3), ca.SX.sym("loop", _parts_loop_size(parts))
    outs = []
    for kind, structure in parts:
        outs += _derivative_expressions(kind, structure, gains, plant, loop)
    # One dense column of every output (one conversion to numpy, not 8 per part): :func:`unpack` splits it.
    return ca.Function("loop_derivatives", [gains, plant, loop], [ca.vertcat(*[ca.vec(o) for o in outs])], ["gains", "plant", "loop"],
                       ["all"])


class BufferedFunction:
    """A mapped Function evaluated on numpy buffers it owns (CasADi's FunctionBuffer): no conversion of its inputs
    and outputs, which for a 72-loop map cost 6 ms against 0.3 ms for the evaluation itself. Every input is passed
    at its full (mapped) size; the output is copied out, so the buffer can be reused at once."""

    def __init__(self, function: ca.Function):
        self.function = function
        self.buffer, self.run = function.buffer()
        self.inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self.outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        for i, a in enumerate(self.inputs):
            self.buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self.outputs):
            self.buffer.set_res(i, memoryview(a))

    def __call__(self, *args) -> list[np.ndarray]:
        for buf, value in zip(self.inputs, args):
            buf[:] = np.asarray(value, dtype=float).ravel(order="F")
        self.run()
        if self.buffer.ret() != 0:
            raise RuntimeError(f"{self.function.name()} failed to evaluate (return code {self.buffer.ret()})")
        return [o.copy() for o in self.outputs]


@cache
def buffered_derivatives(parts: tuple, models: int) -> BufferedFunction:
    """:func:`combined_derivatives_function` on owned buffers (:class:`BufferedFunction`)."""
    return BufferedFunction(combined_derivatives_function(parts, models))


@cache
def buffered_loop_function(kind: str, structure: LoopStructure, models: int) -> BufferedFunction:
    """:func:`mapped_loop_function` with dense outputs, on owned buffers (:class:`BufferedFunction`)."""
    dense = _dense_loop_function(kind, structure)
    return BufferedFunction(dense.map(models) if models > 1 else dense)


@cache
def _dense_loop_function(kind: str, structure: LoopStructure) -> ca.Function:
    base = globals()[_KINDS[kind]](structure)
    gains, plant, loop = ca.SX.sym("gains", 4), ca.SX.sym("plant", 3), ca.SX.sym("loop", structure.n_loop)
    return ca.Function(f"{kind}_dense", [gains, plant, loop], [ca.densify(M) for M in base(gains, plant, loop)],
                       ["gains", "plant", "loop"], ["A", "B", "C", "D"])


def loop_matrices(kind: str, structure: LoopStructure, gains, plants: np.ndarray, loop) -> tuple[np.ndarray, ...]:
    """(A, B, C, D), each (models, rows, cols), of one loop function (``kind`` as :func:`mapped_loop_function`) at the
    plants ``plants`` (3, models), with ``gains`` (4,) for all or (4, models) one column per plant."""
    M = plants.shape[1]
    f = buffered_loop_function(kind, structure, M)
    G = np.asarray(gains, dtype=float)
    G = G if G.ndim == 2 else np.repeat(G[:, None], M, axis=1)
    L = np.repeat(np.asarray(loop, dtype=float)[:, None], M, axis=1)
    out = []
    for i, column in enumerate(f(G, plants, L)):
        rows, cols = f.function.size1_out(i), f.function.size2_out(i) // M
        # Column-major entries of the (rows, M * cols) output: model m's column j is its column m * cols + j.
        out.append(column.reshape(M, cols, rows).transpose(0, 2, 1))
    return tuple(out)


def _parts_loop_size(parts: tuple) -> int:
    """The ``loop`` input's size shared by every part (one magnet's loop)."""
    sizes = {structure.n_loop for _, structure in parts}
    if len(sizes) != 1:
        raise ValueError(f"the parts of one derivative Function must share one magnet's loop parameters, not sizes {sorted(sizes)}")
    return sizes.pop()


def derivative_shapes(parts: tuple) -> list[tuple[int, int]]:
    """(rows, cols) of each output of :func:`combined_derivatives_function` for one model, in order."""
    gains, plant, loop = ca.SX.sym("gains", 4), ca.SX.sym("plant", 3), ca.SX.sym("loop", _parts_loop_size(parts))
    return [o.shape for kind, structure in parts for o in _derivative_expressions(kind, structure, gains, plant, loop)]


def unpack(column, shapes: list[tuple[int, int]]) -> list[np.ndarray]:
    """Split the (total, models) output of :func:`combined_derivatives_function` into (models, rows, cols) arrays."""
    data = _full(column)
    if data.ndim == 1:
        total = sum(r * c for r, c in shapes)
        data = data.reshape(total, -1, order="F")
    out, start = [], 0
    for r, c in shapes:
        block = data[start:start + r * c]  # column-major entries, one column per model
        out.append(block.reshape(c, r, -1).transpose(2, 1, 0))
        start += r * c
    return out


@dataclass(frozen=True)
class StateSpace:
    """A numeric closed loop with named signals (SI)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...] = INPUT_NAMES
    output_names: tuple[str, ...] = OUTPUT_NAMES

    @property
    def poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    @property
    def spectral_abscissa(self) -> float:
        return float(np.max(self.poles.real))

    def channel(self, output: str, input: str) -> StateSpace:
        """The SISO sub-system from one named input to one named output."""
        i, j = self.output_names.index(output), self.input_names.index(input)
        return StateSpace(self.A, self.B[:, [j]], self.C[[i], :], self.D[[i]][:, [j]], self.state_names, (input,), (output,))


def evaluate(structure: LoopStructure, gains, plant, loop=(0.0, 0.0, 0.0)) -> StateSpace:
    """Numeric closed loop for given gains [Ka, Kv, Ki, Kf], plant [m, Kz, KIc] and loop dynamics."""
    A, B, C, D = (np.array(M, dtype=float) for M in closed_loop_function(structure)(gains, plant, loop))
    return StateSpace(A, B, C, D, structure.state_names, output_names=structure.output_names)


def evaluate_loop_gain(structure: LoopStructure, gains, plant, loop=(0.0, 0.0, 0.0)) -> StateSpace:
    """Numeric loop broken at the magnet: the SISO system Ic_injected -> -Ic_controller is L(s)."""
    A, B, C, D = (np.array(M, dtype=float) for M in loop_gain_function(structure)(gains, plant, loop))
    # L = -G(Ic_injected -> Ic_controller): negate so that L is the conventional loop gain.
    return StateSpace(A, B[:, [2]], -C, -D[:, [2]], structure.state_names, ("Ic_injected",), ("loop_gain",))
