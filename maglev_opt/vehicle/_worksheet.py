"""The worksheet's vehicle (section 3, eq. 29-32): 12 module loops composed in CasADi, driving heave, sway, pitch and yaw."""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from ..model.closed_loop import OUTPUT_NAMES, LoopStructure, StateSpace, closed_loop_function
from ._geometry import N_MODULES

BODY_STATES = ("z", "dz", "y", "dy", "theta", "dtheta", "psi", "dpsi")
OUTPUTS = ("y", "z", "theta", "psi")
OUTPUT_ROW = {name: i for i, name in enumerate(OUTPUT_NAMES)}


@cache
def worksheet_vehicle_function(structure: LoopStructure) -> ca.Function:
    """CasADi Function ``worksheet_vehicle(gains, plant, loop, body, pitch_arms, yaw_arms, side)`` -> A, B, C, D, coefficients.

    body = [mass, pitch_inertia, yaw_inertia, cant, pitch_cant, rail_stiffness].
    Each module is a copy of :func:`closed_loop_function`; its force is
    F_i = (m/n) a_i with a_i the module's ``acceleration`` output (eq. 25).
    Inputs (Fd, g1..g12); outputs (y, z, theta, psi, gap_error_1..12, coil_1..12).
    ``coefficients`` (4 x 12) are the factors of a_i in eq. 29-32 and ``cross`` (2 x 2)
    the pitch/yaw angle terms, for comparison with the printed equations.
    """
    module = closed_loop_function(structure)
    gains, plant, loop = ca.SX.sym("gains", 4), ca.SX.sym("plant", 3), ca.SX.sym("loop", 3)
    body = ca.SX.sym("body", 6)
    pitch_arms, yaw_arms, side = ca.SX.sym("pitch_arms", N_MODULES), ca.SX.sym("yaw_arms", N_MODULES), ca.SX.sym("side", N_MODULES)
    mass, I_theta, I_psi, cant, pitch_cant, rail_k = (body[i] for i in range(6))
    Am, Bm, Cm, Dm = module(gains, plant, loop)
    n = structure.n_states
    acc_row = OUTPUT_ROW["acceleration"]

    Xm = ca.SX.sym("Xm", n * N_MODULES)
    Xb = ca.SX.sym("Xb", len(BODY_STATES))
    Fd = ca.SX.sym("Fd")
    g = ca.SX.sym("g", N_MODULES)
    rates, accel, gap_errors, coils = [], [], [], []
    for i in range(N_MODULES):
        xi = Xm[i * n:(i + 1) * n]
        ui = ca.vertcat(Fd, g[i])
        rates.append(ca.mtimes(Am, xi) + ca.mtimes(Bm, ui))
        yi = ca.mtimes(Cm, xi) + ca.mtimes(Dm, ui)
        accel.append(yi[acc_row])
        gap_errors.append(yi[OUTPUT_ROW["gap_error"]])
        coils.append(yi[OUTPUT_ROW["coil_ampere_turns"]])
    a = ca.vertcat(*accel)
    share = mass / N_MODULES  # eq. 25: F_i = (m/n) v_i'
    heave = share * ca.cos(cant) * ca.DM.ones(1, N_MODULES)  # eq. 29
    sway = share * ca.sin(cant) * side.T  # eq. 30
    pitch = share * ca.cos(cant) * pitch_arms.T  # eq. 31 (Fz uses the 35 deg of the module forces)
    yaw = share * ca.sin(cant) * yaw_arms.T  # eq. 32
    coefficients = ca.vertcat(heave, sway, pitch, yaw)
    sum_sq = ca.sumsqr(pitch_arms) * rail_k
    # Slip 4 lives here: cot of the text's 37 deg in pitch, tan of 35 deg in yaw.
    cross = ca.vertcat(ca.horzcat(-sum_sq, -sum_sq / ca.tan(pitch_cant)),
                       ca.horzcat(-sum_sq * ca.tan(cant), -ca.sumsqr(yaw_arms) * rail_k))
    z, dz, y, dy, th, dth, psi, dpsi = (Xb[i] for i in range(8))
    body_rates = ca.vertcat(
        dz, ca.mtimes(heave, a) / mass,
        dy, ca.mtimes(sway, a) / mass,
        dth, (ca.mtimes(pitch, a) + cross[0, 0] * th + cross[0, 1] * psi) / I_theta,
        dpsi, (ca.mtimes(yaw, a) + cross[1, 0] * th + cross[1, 1] * psi) / I_psi,
    )
    X = ca.vertcat(Xm, Xb)
    U = ca.vertcat(Fd, g)
    xdot = ca.vertcat(*rates, body_rates)
    out = ca.vertcat(y, z, th, psi, *gap_errors, *coils)
    mats = [ca.jacobian(xdot, X), ca.jacobian(xdot, U), ca.jacobian(out, X), ca.jacobian(out, U)]
    mats = [ca.substitute(M, ca.vertcat(X, U), ca.SX.zeros(X.numel() + U.numel())) for M in mats]
    return ca.Function("worksheet_vehicle", [gains, plant, loop, body, pitch_arms, yaw_arms, side], mats + [coefficients, cross],
                       ["gains", "plant", "loop", "body", "pitch_arms", "yaw_arms", "side"], ["A", "B", "C", "D", "coefficients", "cross"])


def module_state_names(structure: LoopStructure) -> tuple[str, ...]:
    return tuple(f"{s}_{i + 1}" for i in range(N_MODULES) for s in structure.state_names)


def worksheet_vehicle(structure: LoopStructure, gains, plant, loop, body, layout) -> tuple[StateSpace, np.ndarray, np.ndarray]:
    """Numeric worksheet vehicle: (StateSpace, eq. 29-32 coefficients (4 x 12), angle terms (2 x 2)), all SI."""
    f = worksheet_vehicle_function(structure)
    A, B, C, D, coeff, cross = (np.array(M, dtype=float) for M in f(gains, plant, loop, body, layout.pitch_arms, layout.yaw_arms, layout.side))
    inputs = ("Fd",) + tuple(f"g{i + 1}" for i in range(N_MODULES))
    outputs = OUTPUTS + tuple(f"gap_error_{i + 1}" for i in range(N_MODULES)) + tuple(f"coil_{i + 1}" for i in range(N_MODULES))
    system = StateSpace(A, B, C, D, module_state_names(structure) + BODY_STATES, inputs, outputs)
    return system, coeff, cross
