"""The sampled-data loop: the analog side discretized exactly (ZOH, matrix exponentials) and the digital control law.

What is analog and what is digital:

* analog: the magnet and its force balance, the control coil's lag, the
  anti-aliasing filters (one first-order low-pass per sensor: gap, velocity,
  acceleration, at ``loop.sensor_bandwidth``) and the transport delay
  ``loop.delay`` between the hold and the coil, kept exact (no Pade);
* digital: sampling the three filtered sensors at ``controller.sample_rate``,
  the filtered error e = gap - Kv v - Ka a, the proportional coil command
  Kf e, the superconducting integrator x3 (its ampere-turns Kf x3), the
  saturation of the coil command and the anti-windup; the command is taken by
  the zero-order hold ``controller.computation_delay`` whole samples later.

The analog side is linear and time-invariant between samples with a
piecewise-constant command and piecewise-linear scenario inputs, so one
augmented matrix exponential per sample period gives its exact discrete
model; a transport delay of d whole samples plus a fraction theta splits the
period at theta (the modified z-transform), which is exact too.

The sensors are sampled at t_k^- (just before the hold updates), so an ideal
acceleration sensor reads the force of the command held during the previous
period; there is no algebraic loop in the sampled loop.

A normal-conducting magnet (``structure.normal_conducting``) has one held command, the chopper's: its analog side is
the linearized circuit of :mod:`.closed_loop`, phi' = wc (Ic - dI) with dI = phi + (Kz / KIc)(g - x), where the
continuous loop has it. With an inner current loop that loop is the chopper's own (outside the controller's sampling
and delay, as the continuous loop poses it) and the held command is its current command Ic; without one the held
command is the chopper's voltage dV = R Ic. The digital law (:class:`ChopperLaw`) forms the PI's current command
Ic = Kf ((1 + fb) e + x3), saturates it within the coil's current range and, without an inner loop, the voltage at
the chopper's +-V_max; with anti-windup it integrates the error the saturated command acts on.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import cache, cached_property
from typing import NamedTuple

import casadi as ca
import numpy as np

from ..linalg import expm_balanced
from .closed_loop import INPUT_NAMES, OUTPUT_NAMES, LoopStructure, StateSpace
from .loop_model import LoopModel
from .magnet import OperatingPoint, magnet_force

#: The sampled loop's outputs: the continuous loop's first four. The superconducting ramp rate is not an
#: output here: the held superconducting command changes once a period, so its rate is the increment over the
#: period (analysis.sampled computes it from sc_ampere_turns).
SAMPLED_OUTPUT_NAMES = OUTPUT_NAMES[:4]
#: A normal-conducting magnet's: the gap error, the whole current's deviation (ampere-turns), the chopper's voltage
#: deviation, the acceleration, the flux density's deviation and the current's rate the voltage drives (dV - R dI) / L0.
NORMAL_CONDUCTING_SAMPLED_OUTPUT_NAMES = ("gap_error", "coil_ampere_turns", "voltage", "acceleration", "flux_density", "current_rate")

#: The digital controller's outputs, taken by the hold: control-coil and superconducting-coil ampere-turns.
COMMAND_NAMES = ("coil_command", "sc_command")
#: A normal-conducting magnet's, the first held: with the chopper's inner current loop, its current command (after
#: saturation) and the integrator's share of it; on a voltage-driven chopper, the voltage and the current command it
#: stands for.
CURRENT_LOOP_COMMAND_NAMES = ("current_command", "integral_command")
VOLTAGE_DRIVE_COMMAND_NAMES = ("voltage_command", "current_command")
#: What the digital controller samples: the anti-aliased gap error g - x, magnet velocity and acceleration.
MEASUREMENT_NAMES = ("gap", "velocity", "acceleration")
SENSOR_NAMES = ("gap_sensor", "velocity_sensor", "acceleration_sensor")


def sampled_output_names(structure: LoopStructure) -> tuple[str, ...]:
    return NORMAL_CONDUCTING_SAMPLED_OUTPUT_NAMES if structure.normal_conducting else SAMPLED_OUTPUT_NAMES


def held_command_names(structure: LoopStructure) -> tuple[str, ...]:
    """The commands the hold takes, per loop: both coils' for the hybrid magnet, the chopper's one for a normal-conducting
    magnet (:class:`ChopperLaw`: its current command or its voltage)."""
    return ("chopper_command",) if structure.normal_conducting else COMMAND_NAMES


@cache
def analog_plant_function(structure: LoopStructure) -> ca.Function:
    """CasADi Function ``analog_plant(plant, loop)`` -> (A, B, Cm, Dm, Co, Do) of the analog side.

    Inputs (coil_command, sc_command, Fd, g); measurements (gap, velocity,
    acceleration) after the anti-aliasing filters; outputs as the continuous
    loop's (gap_error, coil_ampere_turns, sc_ampere_turns, acceleration).
    A normal-conducting magnet's: inputs (current command, Fd, g) (a voltage-driven chopper's voltage is R times its
    current command: :func:`sampled_loop` scales the column), outputs :data:`NORMAL_CONDUCTING_SAMPLED_OUTPUT_NAMES`.
    ``loop.delay`` is not in these matrices: the discretization applies it exactly.
    """
    nc = structure.normal_conducting
    plant = ca.SX.sym("plant", 3)
    loop = ca.SX.sym("loop", structure.n_loop)
    m, Kz, KIc = (plant[i] for i in range(3))
    tau, w_sensor = loop[0], loop[1]
    names = analog_state_names(structure)
    n_held = len(held_command_names(structure))
    X = ca.SX.sym("X", len(names))
    U = ca.SX.sym("U", n_held + 2)
    x, v = X[0], X[1]
    Fd, g = U[n_held], U[n_held + 1]
    spring = Kz * (x - g) if structure.stiffness_on_gap else Kz * x
    rates = [v]
    if nc:
        # The linearized circuit (closed_loop's docstring): phi' = wc (Ic - dI), the voltage R dI + L0 phi'.
        w_c, r_turn, l_turn, b_turn = loop[3], loop[4], loop[5], loop[6]
        flux = X[2]
        current = flux + Kz / KIc * (g - x)
        flux_rate = w_c * (U[0] - current)
        voltage = r_turn * current + l_turn * flux_rate
        a = (spring + KIc * current + Fd) / m
        rates += [a, flux_rate]
        raw = ca.vertcat(g - x, v, a)
    else:
        coil_command, sc_command = U[0], U[1]
        coil = X[2] if structure.coil_lag else coil_command
        # The physical gust Fd: the worksheet's Fd/m slip belongs to its algebraic loop, which sampling removes.
        a = (spring + KIc * (coil + sc_command) + Fd) / m
        raw = ca.vertcat(g - x, v, a)
        rates.append(a)
        if structure.coil_lag:
            rates.append((coil_command - coil) / tau)
    measured = raw
    if structure.sensor_filter:
        sensors = X[len(names) - raw.numel():]
        rates.append(w_sensor * (raw - sensors))
        measured = sensors
    xdot = ca.vertcat(*rates)
    if nc:
        outputs = ca.vertcat(g - x, current, voltage, a, b_turn * flux, flux_rate)
    else:
        outputs = ca.vertcat(g - x, coil, sc_command, a)
    mats = [ca.jacobian(xdot, X), ca.jacobian(xdot, U), ca.jacobian(measured, X), ca.jacobian(measured, U),
            ca.jacobian(outputs, X), ca.jacobian(outputs, U)]
    mats = [ca.substitute(M, ca.vertcat(X, U), ca.SX.zeros(X.numel() + U.numel())) for M in mats]
    return ca.Function("analog_plant", [plant, loop], mats, ["plant", "loop"], ["A", "B", "Cm", "Dm", "Co", "Do"])


def analog_state_names(structure: LoopStructure) -> tuple[str, ...]:
    if structure.normal_conducting:
        return ("x", "v", "flux") + (SENSOR_NAMES if structure.sensor_filter else ())
    return ("x", "v") + (("coil",) if structure.coil_lag else ()) + (SENSOR_NAMES if structure.sensor_filter else ())


def zoh_input_matrices(A: np.ndarray, B: np.ndarray, period: float, split: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Phi, Gamma_late, Gamma_early) over one period for an input held at u_early on [0, split), u_late on [split, period).

    x(period) = Phi x(0) + Gamma_early u_early + Gamma_late u_late, exactly.
    """
    n, m = B.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = A, B
    late = expm_balanced(aug * (period - split))
    early = expm_balanced(aug * split) if split > 0 else np.eye(n + m)
    Phi = late[:n, :n] @ early[:n, :n]
    return Phi, late[:n, n:], late[:n, :n] @ early[:n, n:]


def foh_input_matrices(A: np.ndarray, B: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """(Gamma_value, Gamma_slope) for an input w_k + s (t - t_k) over one period (scenario inputs are piecewise linear)."""
    n, m = B.shape
    aug = np.zeros((n + 2 * m, n + 2 * m))
    aug[:n, :n], aug[:n, n:n + m], aug[n:n + m, n + m:] = A, B, np.eye(m)
    E = expm_balanced(aug * period)
    return E[:n, n:n + m], E[:n, n + m:]


@dataclass(frozen=True)
class ChopperLaw:
    """A normal-conducting magnet's chopper in the digital law, in deviations from the operating point (volts and
    ampere-turns, per magnet: each of a module's magnets gets the same command on its own chopper).

    With the chopper's inner current loop the command held is the outer loop's current command Ic, saturated within
    the coil's current range (the whole current between 0 and I_max); the chopper's current controller produces and
    limits its own voltage, outside this law. On a voltage-driven chopper the command held is the voltage dV = R Ic,
    saturated at the chopper's +-V_max (in deviations, -V_max - R I0 to V_max - R I0) and nowhere else: the current is
    then a state of the coil, which the loop holds (its limit is a limit row, not a clip). With anti-windup the
    integrator integrates the error the saturated command acts on: e_hat solves Kf ((1 + fb) e_hat + x3) = (W Ic')_j
    with Ic' the current command the held command stands for (Ic + (dV_sat - dV) / R on a voltage drive;
    :func:`_chopper_terms`).
    """

    resistance: float  # R / N [V per ampere-turn]
    current_loop: bool
    current_low: float = -math.inf  # -N I0 [A]
    current_high: float = math.inf  # N (I_max - I0) [A]
    voltage_low: float = -math.inf  # -V_max - R I0 [V]
    voltage_high: float = math.inf  # V_max - R I0 [V]

    def linear(self) -> ChopperLaw:
        return ChopperLaw(self.resistance, self.current_loop)

    @property
    def command_names(self) -> tuple[str, str]:
        return CURRENT_LOOP_COMMAND_NAMES if self.current_loop else VOLTAGE_DRIVE_COMMAND_NAMES

    @property
    def command_limit(self) -> float:
        """The held command's headroom on the tighter side: N min(I0, I_max - I0) of the current, or V_max - R I0."""
        return min(-self.current_low, self.current_high) if self.current_loop else min(-self.voltage_low, self.voltage_high)

    def saturated(self, first, second) -> np.ndarray:
        """Where the held command is at a bound of its range: the current command, or on a voltage drive the voltage."""
        held = np.asarray(first, dtype=float)
        low, high = (self.current_low, self.current_high) if self.current_loop else (self.voltage_low, self.voltage_high)
        return (held <= low) | (held >= high)

    def command_map(self, Kf: float, feedthrough: float) -> tuple[np.ndarray, np.ndarray]:
        """(Ke, Kx) of the unsaturated held command c = Ke e + Kx x3: Ic = Kf (1 + fb) e + Kf x3, or R times it."""
        k = 1.0 if self.current_loop else self.resistance
        return np.array([k * Kf * (1.0 + feedthrough)]), np.array([k * Kf])

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def chopper_law(coil, saturated: bool = True) -> ChopperLaw:
    """The :class:`ChopperLaw` of a normal-conducting magnet's coil (:class:`~maglev_opt.schema.magnet.NormalConductingCoil`)."""
    law = ChopperLaw(coil.resistance / coil.turns, coil.current_loop)
    if not saturated:
        return law
    N = coil.turns
    return dataclasses.replace(law, current_low=-N * coil.bias_current, current_high=N * (coil.current_limit - coil.bias_current),
                               voltage_low=-coil.voltage_limit - coil.bias_voltage, voltage_high=coil.voltage_limit - coil.bias_voltage)


class StepSignature(NamedTuple):
    """The C step's interface: the state's size, the measurement inputs after it (name, size), the output sizes
    (state_next, coil_command, sc_command)."""

    state: int
    inputs: tuple[tuple[str, int], ...]
    outputs: tuple[int, int, int]


@dataclass(frozen=True)
class ControlLaw:
    """The digital PI with gap, velocity and acceleration feedback of one loop on one module's sensors.

    e = gap - Kv v - Ka a;  coil = sat(Kf e);  e_hat = coil / Kf with anti-windup (else e);
    sc = Kf (x3 + feedthrough e_hat);  x3+ = x3 + increment e_hat.
    ``increment`` is Ki times the integrator's step and ``feedthrough`` Ki times its direct term
    (Tustin: step T', direct term T'/2; forward Euler: T and 0). Back-calculation with tracking
    time 1/Ki makes the integrator integrate the error the saturated coil acts on, e_hat.

    As a law of modules it is one loop on one module (``loops`` itself, ``rows`` [[1]]): its operations are
    :func:`step_terms`, the same sequence as a :class:`VehicleLaw`'s and as the generated C's.
    """

    Ka: float
    Kv: float
    Ki: float
    Kf: float
    increment: float
    feedthrough: float
    coil_limit: float = math.inf
    anti_windup: bool = True
    chopper: ChopperLaw | None = None  # a normal-conducting magnet's (None: the hybrid's coils)
    _coefficients: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def command_names(self) -> tuple[str, str]:
        return COMMAND_NAMES if self.chopper is None else self.chopper.command_names

    @property
    def command_limit(self) -> float:
        """The first command's saturation (the one the anti-windup demonstration overdrives): the coil limit, or the
        chopper's (:attr:`ChopperLaw.command_limit`)."""
        return self.coil_limit if self.chopper is None else self.chopper.command_limit

    @property
    def command_units(self) -> tuple[str, str]:
        """SI units of the two commands: ampere-turns, but a voltage-driven chopper's held command is its voltage."""
        return ("V", "A") if self.chopper is not None and not self.chopper.current_loop else ("A", "A")

    def saturated(self, first, second) -> np.ndarray:
        """Where the law's saturation acted, from its two commands (arrays of one shape): the coil command at +-coil_limit,
        or a chopper's current command or voltage at a bound of its range (:meth:`ChopperLaw.saturated`)."""
        if self.chopper is None:
            return np.abs(np.asarray(first)) >= self.coil_limit
        return self.chopper.saturated(first, second)

    def command_map(self) -> tuple[np.ndarray, np.ndarray]:
        """(Ke, Kx): the unsaturated held commands c = Ke e + Kx x3 of the error e and the integrator x3: the hybrid's
        [Kf e, Kf (x3 + fb e)], or a normal-conducting magnet's chopper command (:meth:`ChopperLaw.command_map`)."""
        if self.chopper is not None:
            return self.chopper.command_map(self.Kf, self.feedthrough)
        return np.array([self.Kf, self.Kf * self.feedthrough]), np.array([0.0, self.Kf])

    @property
    def loops(self) -> tuple[ControlLaw]:
        return (self,)

    @property
    def rows(self) -> np.ndarray:
        return _ONE_MODULE

    n_channels = 1
    n_modules = 1

    @property
    def signature(self) -> StepSignature:
        """state [x3]; one input, the module's [gap, velocity, acceleration]; scalar outputs."""
        return StepSignature(1, (("measurements", 3),), (1, 1, 1))

    @staticmethod
    def sensors(blocks):
        """(gaps, velocities, accelerations) of the step's inputs: the one module's three sensors."""
        (m,) = blocks
        return tuple([v] for v in m)

    def step(self, x3, measurements, dtype=np.float64):
        """(x3_next, coil_command, sc_command) for one sample, in ``dtype`` arithmetic (float32 for the float build)."""
        (state,), (coil,), (sc,) = _numeric_step(self, [x3], [measurements], dtype)
        return state, coil, sc

    def step_blocks(self, state, blocks, dtype=np.float64) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The step on its C signature: (state, input blocks) -> (state_next, coil, sc) as ``dtype`` arrays."""
        return _numeric_step(self, state, blocks, dtype)

    def step_of(self, call):
        """A function on this law's C signature (lists in, lists out) as a step with :meth:`step`'s calling convention."""
        def step(state, measurements):
            (x3,), (coil,), (sc,) = call([state], measurements)
            return x3, coil, sc

        return step

    def linear(self) -> ControlLaw:
        """The same law without saturation (the loop the margins and eigenvalues describe)."""
        return ControlLaw(self.Ka, self.Kv, self.Ki, self.Kf, self.increment, self.feedthrough, math.inf, self.anti_windup,
                          None if self.chopper is None else self.chopper.linear())

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("Ka", "Kv", "Ki", "Kf", "increment", "feedthrough", "coil_limit", "anti_windup")}
        return d if self.chopper is None else d | {"chopper": self.chopper.to_dict()}


_ONE_MODULE = np.ones((1, 1))
_ONE_MODULE.flags.writeable = False


@dataclass(frozen=True)
class VehicleLaw:
    """The digital law of every module: one :class:`ControlLaw` per measurement row, between the measurement
    transform and the allocation, in the operation order of the C step.

    Loop j measures y_j = w_j . y (gap, velocity and acceleration of the modules, w_j = ``rows[j]``), forms its
    error e_j = g_j - Kv_j v_j - Ka_j a_j and command c_j = Kf_j e_j; the modules' coil commands are
    u = sat(W^T c) at +-``coil_limit`` each. With anti-windup each loop integrates the error its saturated
    modules act on, e_hat_j = (W u)_j / Kf_j (back-calculation through the allocation: W W^T = I, so unsaturated
    e_hat = e). The modules' superconducting commands are W^T sc with sc_j = Kf_j (x3_j + fb_j e_hat_j).
    The loop laws' own ``coil_limit`` and ``anti_windup`` are not used: saturation is per module.

    A modal controller has one row per rigid-body channel; the decentralized one the identity, every module its own
    loop with the same law: then each module's controller can run that law alone (:attr:`module_law`).
    """

    loops: tuple[ControlLaw, ...]
    rows: np.ndarray  # (n_loops, n_modules), orthonormal
    coil_limit: float = math.inf
    anti_windup: bool = True
    chopper: ChopperLaw | None = None  # every magnet's chopper (a normal-conducting magnet's), saturated per module
    _coefficients: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    command_names = ControlLaw.command_names
    command_limit = ControlLaw.command_limit
    command_units = ControlLaw.command_units
    saturated = ControlLaw.saturated

    @property
    def n_channels(self) -> int:
        return self.rows.shape[0]

    @property
    def n_modules(self) -> int:
        return self.rows.shape[1]

    @property
    def module_law(self) -> ControlLaw | None:
        """The one law every module runs alone on its own sensors, when there is one: the rows are the identity and
        every loop has the same law. The digital controller is then that law flashed on each module's controller (the
        C of one module); otherwise (rows that combine modules) it is one central step on every module's sensors."""
        W = self.rows
        if W.shape[0] != W.shape[1] or not np.array_equal(W, np.eye(W.shape[0])) or len(set(self.loops)) != 1:
            return None
        one = self.loops[0]
        return dataclasses.replace(one, coil_limit=self.coil_limit, anti_windup=self.anti_windup, chopper=self.chopper)

    @property
    def c_law(self) -> ControlLaw | VehicleLaw:
        """The law the generated C step implements: :attr:`module_law` when there is one, else this law."""
        return self.module_law or self

    def on_modules(self, step):
        """A step of :attr:`c_law`'s calling convention as a step of every module ``(state, gaps, velocities,
        accelerations) -> (state_next, coil, sc)``: the module law once per module, each with its own state."""
        if self.module_law is None:
            return step

        def each(state, *signals):
            out = [step(state[i], tuple(s[i] for s in signals)) for i in range(self.n_modules)]
            return tuple(np.array([o[j] for o in out], dtype=float) for j in range(3))

        return each

    @property
    def signature(self) -> StepSignature:
        """state: the loops' integrators; inputs: every module's gap, velocity and acceleration; outputs per module."""
        n, m = self.n_channels, self.n_modules
        return StepSignature(n, tuple((name, m) for name in MEASUREMENT_NAMES), (n, m, m))

    @staticmethod
    def sensors(blocks):
        return tuple(blocks)

    def step(self, state, *signals, dtype=np.float64):
        """(state_next (n_channels,), first commands (n_modules,), second commands (n_modules,)) in ``dtype`` arithmetic:
        ``signals`` every module's gaps, velocities and accelerations; the commands :attr:`command_names`."""
        return self.step_blocks(state, signals, dtype)

    def step_blocks(self, state, blocks, dtype=np.float64) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _numeric_step(self, state, blocks, dtype)

    def step_of(self, call):
        def step(state, *signals):
            return tuple(np.array(v) for v in call(state, *signals))

        return step

    def linear(self) -> VehicleLaw:
        return VehicleLaw(self.loops, self.rows, math.inf, self.anti_windup, None if self.chopper is None else self.chopper.linear())

    def to_dict(self) -> dict:
        # "channels": the loop laws, one per row (a modal controller's rows are its channels)
        d = {"channels": [c.to_dict() for c in self.loops], "rows": self.rows.tolist(), "coil_limit": self.coil_limit,
             "anti_windup": self.anti_windup}
        return d if self.chopper is None else d | {"chopper": self.chopper.to_dict()}


def _combine(weights, values, zero):
    """sum_i weights[i] values[i] left to right, exact-zero weights skipped (as CasADi's graph drops them) and a weight
    of exactly 1 the value itself (as CasADi's graph simplifies it; IEEE arithmetic leaves the product exact anyway)."""
    total = None
    for w, v in zip(weights, values):
        if w != 0:
            term = v if w == 1 else w * v
            total = term if total is None else total + term
    return zero if total is None else total


def step_terms(law: ControlLaw | VehicleLaw, state, blocks, dtype, clip):
    """The step of ``law`` on scalars of any arithmetic: numpy ``dtype`` scalars (``law.step``) or CasADi SX
    (``dtype`` None: the generated C), so every evaluation runs one sequence of operations. ``state`` is a list of
    the loops' integrators, ``blocks`` the step's inputs (``law.signature``), ``clip(v, lo, hi)`` saturates.

    The allocation of the commands Kf_j e_j is written as A e with A = W^T diag(Kf) (each entry one double
    product): CasADi folds a constant times a constant-times-x into one constant, so writing w (Kf e) would
    make the C round differently from the Python law (the float build must equal it bit for bit). The one module
    of a :class:`ControlLaw` (weight 1) is then e = (gap - Kv v) - Ka a, coil = Kf e, ... operation for operation.
    """
    gaps, velocities, accelerations = law.sensors(blocks)
    W, A, loops, limit, zero = _coefficients(law, dtype)
    errors = [(_combine(w, gaps, zero) - Kv * _combine(w, velocities, zero)) - Ka * _combine(w, accelerations, zero)
              for w, (Ka, Kv, _, _, _) in zip(W, loops)]
    if law.chopper is not None:
        return _chopper_terms(law, state, errors, (W, A, loops, zero), dtype, clip)
    coil = [_combine(row, errors, zero) for row in A]
    if limit is not None:
        coil = [clip(u, -limit, limit) for u in coil]
    state_next, integral = [], []
    for j, (w, (_, _, Kf, fb, inc)) in enumerate(zip(W, loops)):
        e_hat = _combine(w, coil, zero) / Kf if law.anti_windup else errors[j]
        integral.append(state[j] + fb * e_hat)  # sc_j = Kf_j times this
        state_next.append(state[j] + inc * e_hat)
    return state_next, coil, [_combine(row, integral, zero) for row in A]


def _chopper_terms(law, state, errors, coefficients, dtype, clip):
    """:func:`step_terms` of a normal-conducting magnet's law (:class:`ChopperLaw`): per module the current command
    Ic = (A e)_i + (A (x3 + fb e))_i, held saturated within the current range (the chopper's current loop) or as the
    voltage R Ic saturated at the chopper's limits (a voltage drive: its second output is then the current command the
    held voltage stands for, Ic + (V_sat - V) / R).

    With anti-windup each loop integrates e_hat = e + (W d)_j / (Kf_j (1 + fb_j)), d each module's saturation excess
    (the held command's current less the unsaturated one: Ic_sat - Ic, or (V_sat - V) / R on a voltage drive). That is
    the e_hat of Kf ((1 + fb) e_hat + x3) = (W Ic')_j, Ic' the current the held command stands for (W W^T = I), written
    as a correction of e: exactly e where nothing saturated (every difference is then an exact zero), and free of the
    cancellation of x3 that solving for e_hat directly would cost the float build. ``coefficients``: (W, A, loops, zero)
    of :func:`_coefficients`."""
    W, A, loops, zero = coefficients
    r, i_lo, i_hi, v_lo, v_hi = _chopper_coefficients(law, dtype)
    integral = [_combine(row, [state[j] + fb * errors[j] for j, (_, _, _, fb, _) in enumerate(loops)], zero) for row in A]
    unsaturated = [p + q for p, q in zip((_combine(row, errors, zero) for row in A), integral)]
    if law.chopper.current_loop:
        held = [clip(c, i_lo, i_hi) for c in unsaturated] if i_lo is not None else unsaturated
        second = integral
        excess = [h - u for h, u in zip(held, unsaturated)]
    else:
        voltage = [r * c for c in unsaturated]
        held = [clip(v, v_lo, v_hi) for v in voltage] if v_lo is not None else voltage
        excess = [(h - v) / r for h, v in zip(held, voltage)]
        second = [u + d for u, d in zip(unsaturated, excess)]
    if law.anti_windup:
        e_hat = [errors[j] + _combine(w, excess, zero) / gain for j, (w, gain) in enumerate(zip(W, _loop_gains(law, dtype)))]
    else:
        e_hat = errors
    state_next = [state[j] + inc * e_hat[j] for j, (_, _, _, _, inc) in enumerate(loops)]
    return state_next, held, second


def _constants(law, name: str, dtype, build):
    """``build(c)`` kept per law, ``name`` and arithmetic: ``c`` makes a Python float a constant of the arithmetic
    (``dtype`` scalars, or Python floats for CasADi, ``dtype`` None)."""
    key = (name, dtype)
    found = law._coefficients.get(key)
    if found is None:
        found = law._coefficients[key] = build((lambda v: dtype(v)) if dtype is not None else float)
    return found


def _chopper_coefficients(law, dtype):
    """(R / N, current range, voltage range) of ``law.chopper`` as constants of the arithmetic; None for an unbounded range."""
    def build(c):
        ch = law.chopper

        def bound(v):
            return c(v) if math.isfinite(v) else None

        found = (c(ch.resistance), bound(ch.current_low), bound(ch.current_high), bound(ch.voltage_low), bound(ch.voltage_high))
        if (found[1] is None) != (found[2] is None) or (found[3] is None) != (found[4] is None):
            raise ValueError("a chopper's current and voltage ranges are bounded on both sides or on neither")
        return found

    return _constants(law, "chopper", dtype, build)


def _loop_gains(law, dtype):
    """Kf (1 + fb) of each loop, as constants of the arithmetic: the current command per unit of error."""
    return _constants(law, "loop gains", dtype, lambda c: [c(ch.Kf * (1.0 + ch.feedthrough)) for ch in law.loops])


def _coefficients(law, dtype):
    """(W, A = W^T diag(Kf), per loop (Ka, Kv, Kf, feedthrough, increment), the coil limit or None, zero) as constants of
    the arithmetic: ``dtype`` scalars, or Python floats for CasADi (``dtype`` None). Kept per law and arithmetic."""
    return _constants(law, "coefficients", dtype, lambda c: _build_coefficients(law, c))


def _build_coefficients(law, c):
    rows = law.rows
    W = [[c(w) for w in row] for row in rows]
    A = [[c(float(rows[j, i]) * ch.Kf) for j, ch in enumerate(law.loops)] for i in range(rows.shape[1])]
    loops = [tuple(c(getattr(ch, k)) for k in ("Ka", "Kv", "Kf", "feedthrough", "increment")) for ch in law.loops]
    return W, A, loops, c(law.coil_limit) if math.isfinite(law.coil_limit) else None, c(0.0)


def _numeric_step(law, state, blocks, dtype):
    # float64 in Python floats: the same IEEE double operations as numpy's scalars, a few times faster per operation
    arithmetic = float if dtype is np.float64 else dtype
    args = [arithmetic(v) for v in state], [[arithmetic(v) for v in block] for block in blocks]
    out = step_terms(law, *args, arithmetic, _clip)
    return tuple(np.array(part, dtype=dtype) for part in out)


def _clip(v, lo, hi):
    return min(max(v, lo), hi)


def _clip_samples(v, lo, hi):
    return np.minimum(np.maximum(v, lo), hi)  # min(max(v, lo), hi) elementwise


def step_samples(law: ControlLaw | VehicleLaw, state, blocks, dtype=np.float64) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The step of ``law`` at K samples at once: ``state`` (K, ``law.signature.state``) and one (K, size) array per input
    of ``law.signature`` -> (state_next, coil, sc), each (K, size) in ``dtype``.

    :func:`step_terms` on arrays instead of scalars: each elementwise IEEE operation rounds as the scalar one, so row k
    is :meth:`ControlLaw.step` / :meth:`VehicleLaw.step` at sample k bit for bit (the host proof checks that on a
    window); it is not a closed loop (each row's state is given).
    """
    state = np.asarray(state, dtype=dtype)
    K = state.shape[0]
    state = state.reshape(K, -1)
    columns = [[b[:, i] for i in range(b.shape[1])] for b in (np.asarray(b, dtype=dtype).reshape(K, -1) for b in blocks)]
    out = step_terms(law, [state[:, j] for j in range(state.shape[1])], columns, dtype, _clip_samples)
    return tuple(np.column_stack([np.broadcast_to(np.asarray(v, dtype=dtype), (K,)) for v in part]) for part in out)


@dataclass(frozen=True)
class DiscreteStateSpace(StateSpace):
    """A discrete-time system x_{k+1} = A x_k + B u_k, y_k = C x_k + D u_k with period ``dt``."""

    dt: float = 0.0

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.poles)))


@dataclass(frozen=True)
class SampledLoop:
    """The analog side of one loop at one sample rate, discretized exactly; combine it with a :class:`ControlLaw`.

    The buffer holds the last ``hold_lag + 1`` commands c_{k-1} ... c_{k-1-hold_lag}, where
    ``hold_lag`` = computation delay + whole samples of the transport delay; ``split`` is the
    fraction of the transport delay left over, at which the period is split.
    """

    model: LoopModel
    period: float
    computation_delay: int
    A: np.ndarray  # the analog side, continuous time
    B: np.ndarray
    Cm: np.ndarray
    Dm: np.ndarray
    Co: np.ndarray
    Do: np.ndarray
    Phi: np.ndarray
    Gamma_late: np.ndarray
    Gamma_early: np.ndarray
    Gw_value: np.ndarray
    Gw_slope: np.ndarray
    hold_lag: int
    split: float
    state_names: tuple[str, ...]
    plant: OperatingPoint  # the plant these matrices are of (the model's, or a model of its uncertainty set)

    @property
    def n_analog(self) -> int:
        return self.A.shape[0]

    @property
    def sample_rate_hz(self) -> float:
        return 1.0 / self.period

    @property
    def n_held(self) -> int:
        """Commands the hold takes per sample: coil and superconducting command, or a normal-conducting magnet's chopper
        command (its current command, or a voltage drive's voltage)."""
        return len(held_command_names(self.model.structure))

    n_commands = n_held

    @property
    def n_measurements(self) -> int:
        return self.Cm.shape[0]

    @property
    def n_outputs(self) -> int:
        return self.Co.shape[0]

    @property
    def output_names(self) -> tuple[str, ...]:
        return sampled_output_names(self.model.structure)

    @property
    def n_states(self) -> int:
        """Analog states, the integrator x3 and the buffered commands."""
        return self.n_analog + 1 + self.n_held * (self.hold_lag + 1)

    controller_states = ()  # the shape of the controller state: one integrator

    def _maps(self, law: ControlLaw, broken: bool):
        """The loop's one-step affine maps: (A, B_w, B_s, B_e, C_e, C_out, D_out) in the state [x, x3, buffer].

        With ``broken`` the controller's error is the input e_k (the loop opened at e, where the loop
        is one scalar signal; a normal-conducting magnet's inner current loop stays closed); the measured error is
        the output C_e.
        """
        n, nh = self.n_analog, self.n_held
        nb = nh * (self.hold_lag + 1)
        N = n + 1 + nb
        Cm_u, Dm_w = self.Dm[:, :nh], self.Dm[:, nh:]
        M = np.zeros((1, self.n_measurements))
        M[0, :3] = (1.0, -law.Kv, -law.Ka)
        last = slice(N - nh, N)  # c_{k-1-hold_lag}: the command held just before t_k
        # the measurements y_k = Y_x xi_k + Y_w w_k, the measured error e_k = M y_k
        Y_x = np.zeros((self.n_measurements, N))
        Y_x[:, :n] = self.Cm
        Y_x[:, last] = Cm_u
        E_x, E_w = M @ Y_x, M @ Dm_w
        # error the controller uses: measured (closed) or injected (broken)
        e_x, e_w, e_in = (np.zeros((1, N)), np.zeros((1, 2)), np.ones((1, 1))) if broken else (E_x, E_w, np.zeros((1, 1)))
        # command c_k = Ke e + Kx x3 (the hybrid's [Kf e, Kf (x3 + fb e)]; a chopper's command)
        x3 = np.zeros((1, N))
        x3[0, n] = 1.0
        Ke, Kx = law.command_map()
        c_x = Ke[:, None] * e_x + Kx[:, None] * x3
        c_w = Ke[:, None] * e_w
        c_e = Ke[:, None] * e_in
        A = np.zeros((N, N))
        Bw, Bs, Be = np.zeros((N, 2)), np.zeros((N, 2)), np.zeros((N, 1))
        A[:n, :n] = self.Phi
        Bw[:n], Bs[:n] = self.Gw_value, self.Gw_slope
        # plant input on the early part of the period: c_{k-1-hold_lag}; on the late part: c_{k-hold_lag}
        A[:n, last] += self.Gamma_early
        if self.hold_lag == 0:
            A[:n] += self.Gamma_late @ c_x
            Bw[:n] += self.Gamma_late @ c_w
            Be[:n] += self.Gamma_late @ c_e
        else:
            j = n + 1 + nh * (self.hold_lag - 1)
            A[:n, j:j + nh] += self.Gamma_late
        A[n] = x3[0] + law.increment * e_x[0]
        Bw[n] = law.increment * e_w[0]
        Be[n] = law.increment * e_in[0]
        # buffer shift: c_k enters, the oldest leaves
        A[n + 1:n + 1 + nh] = c_x
        Bw[n + 1:n + 1 + nh] = c_w
        Be[n + 1:n + 1 + nh] = c_e
        for i in range(1, self.hold_lag + 1):
            A[n + 1 + nh * i:n + 1 + nh * (i + 1), n + 1 + nh * (i - 1):n + 1 + nh * i] = np.eye(nh)
        C_out = np.zeros((self.n_outputs, N))
        C_out[:, :n] = self.Co
        C_out[:, last] = self.Do[:, :nh]
        return A, Bw, Bs, Be, E_x, E_w, C_out, self.Do[:, nh:]

    def right_limit_rows(self, law: ControlLaw) -> np.ndarray:
        """The outputs just after the hold takes period k's new command (at t_k + split), as rows on the ramp state
        z_k = (xi_k, w_k, slope_k) of :func:`~maglev_opt.analysis.sampled.ramp_step_matrix`, of the unsaturated loop.

        An output with a direct term in the held command (a normal-conducting magnet's voltage and current rate) jumps
        there: its largest value over a period can be this right limit, which the samples at t_k^- do not see.
        x(t_k + split) = e^{A split} x_k + (the early command, the scenario's value and slope over the split), exactly.
        """
        A_cl, Bw_cl, _, _, _, _, _, _ = self._maps(law.linear(), broken=False)
        n, nh, lag = self.n_analog, self.n_held, self.hold_lag
        N = A_cl.shape[0]
        dim = N + 4
        last = slice(N - nh, N)  # the early command c_{k-1-lag}
        late = np.zeros((nh, dim))  # the late command c_{k-lag}: computed at t_k (lag 0) or in the buffer
        if lag == 0:
            late[:, :N], late[:, N:N + 2] = A_cl[n + 1:n + 1 + nh], Bw_cl[n + 1:n + 1 + nh]
        else:
            j = n + 1 + nh * (lag - 1)
            late[:, j:j + nh] = np.eye(nh)
        x_s, w_s = np.zeros((n, dim)), np.zeros((2, dim))
        w_s[:, N:N + 2] = np.eye(2)
        if self.split_maps is not None:
            x_s[:, :n], x_s[:, last], x_s[:, N:N + 2], x_s[:, N + 2:] = self.split_maps
            w_s[:, N + 2:] = self.split * np.eye(2)
        else:
            x_s[:, :n] = np.eye(n)
        return self.Co @ x_s + self.Do[:, :nh] @ late + self.Do[:, nh:] @ w_s

    def state_labels(self) -> tuple[str, ...]:
        names = held_command_names(self.model.structure)
        buffer = tuple(f"{c}[k-{i + 1}]" for i in range(self.hold_lag + 1) for c in names)
        return self.state_names + ("x3",) + buffer

    def closed_loop(self, law: ControlLaw) -> DiscreteStateSpace:
        """The linear discrete closed loop from (Fd, g) (held values; slopes enter :meth:`closed_loop_slopes`)."""
        A, Bw, _, _, _, _, C, D = self._maps(law.linear(), broken=False)
        return DiscreteStateSpace(A, Bw, C, D, self.state_labels(), INPUT_NAMES, self.output_names, self.period)

    def closed_loop_slopes(self, law: ControlLaw) -> np.ndarray:
        return self._maps(law.linear(), broken=False)[2]

    def loop_gain(self, law: ControlLaw) -> DiscreteStateSpace:
        """L(z), the loop opened at the controller's error: injected e -> minus the measured e."""
        A, _, _, Be, E_x, _, _, _ = self._maps(law.linear(), broken=True)
        return DiscreteStateSpace(A, Be, -E_x, np.zeros((1, 1)), self.state_labels(), ("e_injected",), ("loop_gain",), self.period)

    def measure(self, x: np.ndarray, held: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The sampled sensors at t_k^-: analog state, the command held just before t_k, scenario inputs."""
        nh = self.n_held
        return self.Cm @ x + self.Dm[:, :nh] @ held + self.Dm[:, nh:] @ w

    def outputs(self, x: np.ndarray, held: np.ndarray, w: np.ndarray) -> np.ndarray:
        nh = self.n_held
        return self.Co @ x + self.Do[:, :nh] @ held + self.Do[:, nh:] @ w

    def force_correction(self, x: np.ndarray, held: np.ndarray, w: np.ndarray) -> float:
        """Magnet force K (I0 + Ic)^2 / z^2 - F0 minus its linearization Kz (x - g) + KIc Ic, at one instant [N].

        z = z0 - (x - g) is the air gap and Ic = coil + sc the controller's ampere-turns; zero to first order.
        """
        p = self.plant
        coil = x[2] if self.model.structure.coil_lag else held[0]
        Ic = coil + held[1]
        d = x[0] - w[1]
        return magnet_force(p.magnet_constant, p.ampere_turns + Ic, p.gap - d) - p.force - (p.stiffness * d + p.current_gain * Ic)

    def advance(self, x: np.ndarray, early: np.ndarray, late: np.ndarray, w: np.ndarray, slope: np.ndarray) -> np.ndarray:
        """The analog state one period later, exactly."""
        return self.Phi @ x + self.Gamma_early @ early + self.Gamma_late @ late + self.Gw_value @ w + self.Gw_slope @ slope

    @cached_property
    def split_maps(self) -> tuple[np.ndarray, ...] | None:
        """(e^{A split}, the early command's, the scenario value's and slope's matrices over the split), or None (no split)."""
        if self.split <= 0:
            return None
        nh = self.n_held
        Phi_e, G_e, _ = zoh_input_matrices(self.A, self.B[:, :nh], self.split, 0.0)
        return (Phi_e, G_e, *foh_input_matrices(self.A, self.B[:, nh:], self.split))

    def right_limit(self, x: np.ndarray, early: np.ndarray, late: np.ndarray, w: np.ndarray, slope: np.ndarray) -> np.ndarray:
        """The outputs just after the hold takes the period's new command ``late`` (at t_k + split), exactly."""
        if self.split_maps is not None:
            Phi_e, G_e, Gv_e, Gs_e = self.split_maps
            x = Phi_e @ x + G_e @ early + Gv_e @ w + Gs_e @ slope
            w = w + self.split * slope
        return self.outputs(x, late, w)

    @staticmethod
    def module_step(step):
        """A step of the law of this loop's module as a step of this loop: the same step (cf. :meth:`ChannelLoops.module_step`)."""
        return step

    @staticmethod
    def module_sensors(measurements: np.ndarray) -> np.ndarray:
        """Recorded measurements (N, 3) as the module's sensors read them: the same (cf. :meth:`ChannelLoops.module_sensors`)."""
        return measurements


def sampled_loop(model: LoopModel, sample_rate_hz: float, computation_delay: int, plant=None) -> SampledLoop:
    """Discretize the analog side of ``model`` exactly at ``sample_rate_hz`` (the model's plant unless ``plant`` is given)."""
    if model.sampling_delay:
        raise ValueError("the sampled loop holds the zero-order hold and the computation delay itself: discretize the "
                         "problem's own loop model, not one with a sampling delay (LoopModel.with_sampling)")
    structure = model.structure
    params = (plant or model.plant).parameters
    A, B, Cm, Dm, Co, Do = (np.array(M, dtype=float) for M in analog_plant_function(structure)(params, list(model.loop_parameters)))
    if model.coil is not None and not model.coil.current_loop:
        # A voltage-driven chopper holds the voltage dV = R Ic: the current command's column per volt (wc = R / L0, so
        # phi' = wc (dV / R - dI) = (dV - R dI) / L0, the circuit itself).
        per_volt = model.coil.turns / model.coil.resistance
        for M in (B, Dm, Do):
            M[:, 0] *= per_volt
    T = 1.0 / sample_rate_hz
    delay = model.loop_parameters[2] if structure.pade_order else 0.0
    whole = int(math.floor(delay / T + 1e-12))
    split = delay - whole * T
    if split < 1e-12 * T:
        split = 0.0
    nh = len(held_command_names(structure))
    Phi, G_late, G_early = zoh_input_matrices(A, B[:, :nh], T, split)
    Gw_value, Gw_slope = foh_input_matrices(A, B[:, nh:], T)
    return SampledLoop(model, T, computation_delay, A, B, Cm, Dm, Co, Do, Phi, G_late, G_early, Gw_value, Gw_slope,
                       computation_delay + whole, split, analog_state_names(structure), plant or model.plant)


@dataclass(frozen=True)
class ChannelLoops:
    """The channel loops side by side, for stepping the law of all modules (:class:`VehicleLaw`) against them.

    On the rigid body (linearized magnet, no passive coupling) the module combination w_j . x of channel j is
    exactly the channel's own loop at its plant, driven by the combination w_j . u of the module commands; the
    force-free combinations move nothing. So the modules' measurements are W^T (the channels' measurements)
    and each channel's loop takes W (the module commands): :meth:`module_step` wraps a step of all modules
    into a step of the channels for :func:`~maglev_opt.analysis.sampled.simulate_sampled`. Commands and
    measurements are stacked channel after channel (coil, sc; gap, velocity, acceleration).
    """

    loops: tuple[SampledLoop, ...]
    rows: np.ndarray  # (n_channels, n_modules)

    def __post_init__(self):
        first = self.loops[0]
        if any(lp.period != first.period or lp.hold_lag != first.hold_lag or lp.split != first.split for lp in self.loops):
            raise ValueError("the channel loops must share the period and the delays")

    @property
    def period(self) -> float:
        return self.loops[0].period

    @property
    def hold_lag(self) -> int:
        return self.loops[0].hold_lag

    @property
    def n_analog(self) -> int:
        return sum(lp.n_analog for lp in self.loops)

    @property
    def n_held(self) -> int:
        """Held commands per channel (:attr:`SampledLoop.n_held`)."""
        return self.loops[0].n_held

    @property
    def n_commands(self) -> int:
        return self.n_held * len(self.loops)

    @property
    def n_measurements(self) -> int:
        return self.loops[0].n_measurements * len(self.loops)

    @property
    def n_outputs(self) -> int:
        return self.loops[0].n_outputs * len(self.loops)

    @property
    def output_names(self) -> tuple[str, ...]:
        return self.loops[0].output_names

    @property
    def controller_states(self) -> tuple[int]:
        return (len(self.loops),)

    @cached_property
    def _stacked(self) -> dict:
        """Every channel loop's matrices side by side: block diagonal in the analog states and the commands (stacked
        channel after channel), the scenario inputs shared. One product per signal and sample instead of one per channel."""
        from scipy.linalg import block_diag

        def diag(get):
            return block_diag(*[get(lp) for lp in self.loops])

        def shared(get):
            return np.vstack([get(lp) for lp in self.loops])

        nh = self.n_held
        stacked = {"Cm": diag(lambda lp: lp.Cm), "Dm_u": diag(lambda lp: lp.Dm[:, :nh]), "Dm_w": shared(lambda lp: lp.Dm[:, nh:]),
                   "Co": diag(lambda lp: lp.Co), "Do_u": diag(lambda lp: lp.Do[:, :nh]), "Do_w": shared(lambda lp: lp.Do[:, nh:]),
                   "Phi": diag(lambda lp: lp.Phi), "Gamma_early": diag(lambda lp: lp.Gamma_early),
                   "Gamma_late": diag(lambda lp: lp.Gamma_late), "Gw_value": shared(lambda lp: lp.Gw_value),
                   "Gw_slope": shared(lambda lp: lp.Gw_slope)}
        if self.loops[0].split_maps is not None:  # the channels share the split (__post_init__)
            stacked.update({"split_Phi": diag(lambda lp: lp.split_maps[0]), "split_early": diag(lambda lp: lp.split_maps[1]),
                            "split_value": shared(lambda lp: lp.split_maps[2]), "split_slope": shared(lambda lp: lp.split_maps[3])})
        return stacked

    def measure(self, x, held, w):
        """Every channel's :meth:`SampledLoop.measure` on its slice of the analog state and of the held commands."""
        m = self._stacked
        return m["Cm"] @ x + m["Dm_u"] @ held + m["Dm_w"] @ w

    def outputs(self, x, held, w):
        m = self._stacked
        return m["Co"] @ x + m["Do_u"] @ held + m["Do_w"] @ w

    def advance(self, x, early, late, w, slope):
        m = self._stacked
        return m["Phi"] @ x + m["Gamma_early"] @ early + m["Gamma_late"] @ late + m["Gw_value"] @ w + m["Gw_slope"] @ slope

    def right_limit(self, x, early, late, w, slope):
        """Every channel's :meth:`SampledLoop.right_limit`, side by side."""
        m = self._stacked
        if "split_Phi" in m:
            x = m["split_Phi"] @ x + m["split_early"] @ early + m["split_value"] @ w + m["split_slope"] @ slope
            w = w + self.loops[0].split * slope
        return self.outputs(x, late, w)

    def module_step(self, step):
        """``step(state, gaps, velocities, accelerations) -> (state_next, first, second)`` of all modules (the hybrid's
        coil and superconducting commands, or a chopper's two) as a step of the channels: ``(state, channel measurements)
        -> (state_next, W first, W second)``."""
        W, per = self.rows, self.loops[0].n_measurements

        def channel_step(state, measurements):
            y = W.T @ np.asarray(measurements, dtype=float).reshape(-1, per)  # (n_modules, per)
            state_next, first, second = step(state, *y.T)
            return state_next, W @ np.asarray(first, dtype=float), W @ np.asarray(second, dtype=float)

        return channel_step

    def module_sensors(self, measurements: np.ndarray) -> np.ndarray:
        """Recorded channel measurements (N, p n_channels) as the modules' sensors read them, (N, p n_modules):
        every module's gap, then every velocity, then every acceleration (the central step's inputs)."""
        per = self.loops[0].n_measurements
        return np.stack([m.reshape(-1, per).T @ self.rows for m in measurements]).reshape(len(measurements), -1)
