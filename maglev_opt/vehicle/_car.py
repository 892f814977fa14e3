"""The car written once: carriers, passive suspension, magnets and controller channels as one CasADi expression.

:func:`car_equations` writes the equations of motion of a car: the carriers' mass matrix, the passive springs and
dampers (air springs, and the magnets' fringing field across the rails), every magnet's force along its axis and
every controller channel, the one loop description on a unit mass with no magnet
(:func:`~maglev_opt.model.closed_loop.closed_loop_function`). Two magnet laws plug into the same wiring:

* :class:`LinearMagnets`, [Kz, KIc] per magnet: the linear car of :func:`~maglev_opt.vehicle.coupled_vehicle`
  (its matrices are the Jacobians of these equations at the equilibrium);
* :class:`Magnets`, the force law K I^2 / z^2 (:func:`~maglev_opt.model.magnet.force_above_preload`) with every
  control coil clipped at its limit and the gap floored (:func:`~maglev_opt.model.magnet.force_gap`): the nonlinear
  car of :class:`~maglev_opt.vehicle.NonlinearVehicleModel`, whose Jacobian at the equilibrium is the linear car's
  (the magnet's Kz = 2 F0 / z0 and KIc = 2 F0 / I0 are the linear law's).

A normal-conducting magnet (``structure.normal_conducting``) has its current as an electrical state, one per magnet,
behind the channels' commands (the controller is ``structure.controller``, the hybrid's law with an ideal coil):

* :class:`LinearCoils`, the flux state phi_i of model/closed_loop.py (phi' = wc (Ic - dI), dI = phi - (Kz/KIc) times
  the misalignment), the linear car;
* :class:`Coils`, the flux linkage's deviation, lambda' = V - R I with I = lambda / L(z), the chopper's voltage and the
  command clipped at their limits: the nonlinear car.

States X = (q, q', controller states of channel 1, 2, ...; a normal-conducting magnet's electrical state follows its
channel's integrator where every channel is one magnet's (the decentralized controller: each module's states are then
the module loop's, in its order), else the magnets' states come last); inputs U = (loads Fz, Fy, g_1..g_n), deviations
from the equilibrium. The accelerations q'' are an algebraic variable W: the accelerometers feed the coil command, so W solves
the residual M W - forces(W) = 0. Where that residual is affine in W (every linear car; a nonlinear car whose
accelerometers reach the coils only through coil or sensor dynamics) one Newton step from W = 0 solves it exactly
(:meth:`CarEquations.explicit`); otherwise its caller iterates on :attr:`CarEquations.residual`.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..model.closed_loop import OUTPUT_NAMES, LoopStructure, closed_loop_function
from ..model.magnet import force_above_preload, force_gap

OUT = {name: i for i, name in enumerate(OUTPUT_NAMES)}
N_LOADS = 2  # Fz, Fy


@dataclass(frozen=True)
class CarParameters:
    """The car's matrices, symbolic (``casadi.SX``, for a Function of them) or numeric (``casadi.DM``, for one car).

    gains (4 x n_channels): [Ka, Kv, Ki, Kf] per channel; loop (3): the loop dynamics; mass_matrix (n_dof x n_dof);
    axis_rows J (n_magnets x n_dof), each carrier's (z, y, phi, theta, psi) onto each magnet axis; channels
    (n_channels x n_magnets), the module combination each channel sees and drives; passive_stiffness,
    passive_damping (n_dof x n_dof) and passive_rail (n_dof x n_magnets), the generalized passive force
    -K q + R g - C q'; load_rows (n_dof x 2), the loads' generalized forces.
    """

    gains: object
    loop: object
    mass_matrix: object
    axis_rows: object
    channels: object
    passive_stiffness: object
    passive_damping: object
    load_rows: object
    passive_rail: object


@dataclass(frozen=True)
class LinearMagnets:
    """Each magnet's linearized force along its axis: Kz (J q - g) + KIc (coil + sc), ``magnet`` (n x 2) = [Kz, KIc]."""

    magnet: object
    states_per_magnet = 0

    def forces(self, misalignment, coil_command, sc, states=None):
        return {"force": self.magnet[:, 0] * misalignment + self.magnet[:, 1] * (coil_command + sc)}


@dataclass(frozen=True)
class LinearCoils:
    """A normal-conducting magnet's linearized force and circuit (model/closed_loop.py's, per magnet): the flux state
    phi_i, the current dI = phi - (Kz/KIc) (J q - g), the force Kz (J q - g) + KIc dI, phi' = wc (Ic - dI);
    ``magnet`` (n x 2) = [Kz, KIc], ``coil`` the loop's (wc, R/N, L0/N, B0/I0)."""

    magnet: object
    coil: object
    states_per_magnet = 1

    def forces(self, misalignment, coil_command, sc, flux):
        kz, kic = self.magnet[:, 0], self.magnet[:, 1]
        wc, resistance, inductance, flux_density = (self.coil[i] for i in range(4))
        current = flux - kz / kic * misalignment
        rate = wc * (coil_command + sc - current)
        return {"force": kz * misalignment + kic * current, "rates": rate, "current": current,
                "voltage": resistance * current + inductance * rate, "flux_density": flux_density * flux, "current_rate": rate}


@dataclass(frozen=True)
class Magnets:
    """Each magnet's force law: F_i (r^2 - 1), r = (I / I0)(z0_i / gap_i), its control coil clipped at +-coil_limit.

    ``preload`` (n): F_i, each magnet's share of the load at the equilibrium (its K_i = F_i z0_i^2 / I0^2);
    ``nominal_gap`` (n): z0_i; ``ampere_turns``: I0, the loop's; the gap is z0_i - (J q - g)_i, floored for the force.
    """

    preload: object
    nominal_gap: object
    ampere_turns: float
    coil_limit: float

    states_per_magnet = 0

    def forces(self, misalignment, coil_command, sc, states=None):
        raw_gap = self.nominal_gap - misalignment
        gap = force_gap(raw_gap, self.nominal_gap, ca.fmax)
        coil = ca.fmin(ca.fmax(coil_command, -self.coil_limit), self.coil_limit)
        ratio = (self.ampere_turns + coil + sc) / self.ampere_turns
        return {"force": force_above_preload(self.preload, ratio, self.nominal_gap / gap), "gap": raw_gap, "coil": coil}


@dataclass(frozen=True)
class Coils:
    """Each normal-conducting magnet's force law and circuit: the flux linkage lambda_i = L0 I0 + state_i, the current
    I = lambda z / (L0 z0_i) (L(z) = L0 z0 / z), the force F_i (r^2 - 1) with r = (I / I0)(z0_i / gap_i), the command
    Ic = I0 + (coil + sc) / N (clipped to [0, I_max] as the current loop's reference), the chopper's voltage
    R I + L0 wc (Ic - I) (R Ic without an inner current loop: the voltage drive, whose current is the coil's state)
    clipped to +-V_max, and lambda' = V - R I.

    ``coil`` is the magnet's :class:`~maglev_opt.schema.magnet.NormalConductingCoil` (currents per turn); ``coil`` in
    the signals is the ampere-turns' swing N (I - I0), the linear car's coil_i.
    """

    preload: object
    nominal_gap: object
    coil: object
    states_per_magnet = 1

    def forces(self, misalignment, coil_command, sc, linkage):
        c = self.coil
        raw_gap = self.nominal_gap - misalignment
        gap = force_gap(raw_gap, self.nominal_gap, ca.fmax)
        current = (c.inductance * c.bias_current + linkage) * gap / (c.inductance * self.nominal_gap)
        wanted = c.bias_current + (coil_command + sc) / c.turns
        # the current loop's reference is held within the coil's range; a voltage drive's command is its voltage R Ic,
        # limited by the chopper alone (its current is a state, held by the loop)
        law = (c.resistance * current + c.inductance * c.current_bandwidth * (ca.fmin(ca.fmax(wanted, 0.0), c.current_limit) - current)
               if c.current_loop else c.resistance * wanted)
        voltage = ca.fmin(ca.fmax(law, -c.voltage_limit), c.voltage_limit)
        force = force_above_preload(self.preload, current / c.bias_current, self.nominal_gap / gap)
        return {"force": force, "rates": voltage - c.resistance * current, "gap": raw_gap,
                "coil": c.turns * (current - c.bias_current), "voltage": voltage, "current": current}


@dataclass(frozen=True)
class CarEquations:
    """The car's symbols and expressions; every expression may depend on the algebraic accelerations W."""

    X: ca.SX
    U: ca.SX
    W: ca.SX
    xdot: ca.SX
    residual: ca.SX  # M W - generalized forces(W): zero at the car's accelerations
    signals: dict  # name -> SX: q, gap_errors, coil_command (the allocated command), sc, and the law's own (force, gap, coil)

    def explicit(self, *expressions) -> list:
        """The expressions with W solved by one Newton step from W = 0: exact where the residual is affine in W."""
        zero = ca.SX.zeros(self.W.numel())
        solved = -ca.solve(ca.jacobian(self.residual, self.W), ca.substitute(self.residual, self.W, zero))
        return [ca.substitute(e, self.W, solved) for e in expressions]


def car_equations(structure: LoopStructure, p: CarParameters, magnets, n_magnets: int, n_dof: int, n_channels: int,
                  magnet_of_channel: tuple[int, ...] | None = None) -> CarEquations:
    """The car's equations (see the module docstring) for ``magnets`` (:class:`LinearMagnets`, :class:`Magnets`,
    :class:`LinearCoils` or :class:`Coils`); ``magnet_of_channel`` (:func:`magnet_of_channel`) where each channel
    drives one magnet of its own."""
    controller = structure.controller
    n_c = controller.n_states - 2  # controller states per channel: all but the module's own x, v
    loop_fn = closed_loop_function(controller)
    q, dq = ca.SX.sym("q", n_dof), ca.SX.sym("dq", n_dof)
    xc = ca.SX.sym("xc", n_c * n_channels)
    xe = ca.SX.sym("xe", magnets.states_per_magnet * n_magnets)  # the magnets' electrical states (normal-conducting)
    loads, g = ca.SX.sym("loads", N_LOADS), ca.SX.sym("g", n_magnets)
    W = ca.SX.sym("W", n_dof)
    M, J, Wc = p.mass_matrix, p.axis_rows, p.channels

    # Across the rails: the fringing-field spring on the magnet-to-rail misalignment (body minus rail), with the
    # eddy-current damping that keeps roll from ringing; the air springs and their dampers between the carriers.
    generalized = ca.mtimes(p.load_rows, loads) - ca.mtimes(p.passive_stiffness, q) + ca.mtimes(p.passive_rail, g) - ca.mtimes(p.passive_damping, dq)
    x_mod, v_mod, a_mod = ca.mtimes(J, q), ca.mtimes(J, dq), ca.mtimes(J, W)
    ctrl_rates, coil_ch, sc_ch = [], [], []
    for j in range(n_channels):
        Ac, Bc, Cc, Dc = loop_fn(p.gains[:, j], ca.DM([1.0, 0.0, 0.0]), p.loop[:controller.n_loop])
        w = Wc[j, :]
        X_j = ca.vertcat(ca.mtimes(w, x_mod), ca.mtimes(w, v_mod), xc[j * n_c:(j + 1) * n_c])
        U_j = ca.vertcat(ca.mtimes(w, a_mod), ca.mtimes(w, g))
        ctrl_rates.append((ca.mtimes(Ac, X_j) + ca.mtimes(Bc, U_j))[2:])
        y_j = ca.mtimes(Cc, X_j) + ca.mtimes(Dc, U_j)
        coil_ch.append(y_j[OUT["coil_ampere_turns"]])
        sc_ch.append(y_j[OUT["sc_ampere_turns"]])
    coil_command = ca.mtimes(Wc.T, ca.vertcat(*coil_ch))  # each magnet's share of the channels' commands
    scs = ca.mtimes(Wc.T, ca.vertcat(*sc_ch))
    law = magnets.forces(x_mod - g, coil_command, scs, xe)  # along each magnet axis (elementwise)
    generalized += ca.mtimes(J.T, law["force"])
    signals = {"q": q, "gap_errors": g - x_mod, "coil_command": coil_command, "sc": scs, **law}
    electrical_rates = law.get("rates", ca.SX(0, 1))
    if magnets.states_per_magnet and magnet_of_channel is not None:
        # Module j's states (x3_j, electrical_j, the rest of its controller): the module loop's order.
        X, xdot = [q, dq], [dq, W]
        for j, m in enumerate(magnet_of_channel):
            # (row slices: a 1 x 1 SX sliced [1:] is 1 x 0, which vertcat counts as a row)
            X += [xc[j * n_c, :], xe[m, :], xc[j * n_c + 1:(j + 1) * n_c, :]]
            xdot += [ctrl_rates[j][0, :], electrical_rates[m, :], ctrl_rates[j][1:, :]]
        return CarEquations(ca.vertcat(*X), ca.vertcat(loads, g), W, ca.vertcat(*xdot), ca.mtimes(M, W) - generalized, signals)
    return CarEquations(ca.vertcat(q, dq, xc, xe), ca.vertcat(loads, g), W, ca.vertcat(dq, W, *ctrl_rates, electrical_rates),
                        ca.mtimes(M, W) - generalized, signals)


def magnet_of_channel(channels) -> tuple[int, ...] | None:
    """The magnet each channel drives where every channel drives one magnet of its own (the decentralized controller),
    else None: a normal-conducting car then orders each module's states as the module loop does (:func:`car_equations`)."""
    rows = np.atleast_2d(np.asarray(channels, dtype=float))
    if rows.shape[0] != rows.shape[1] or np.any((rows != 0).sum(axis=1) != 1):
        return None
    which = tuple(int(i) for i in np.abs(rows).argmax(axis=1))
    return which if len(set(which)) == rows.shape[1] else None
