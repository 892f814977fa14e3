"""The coupled rigid-body vehicle (physics mode): every module's gap follows the body, every module's force moves it.

Each module's controller is taken from the one loop description
(:func:`~maglev_opt.model.closed_loop.closed_loop_function`) evaluated on a
unit mass with no magnet (plant = [1, 0, 0]): there the loop's ``Fd`` input *is*
the acceleration the accelerometer reads and its ``x, v`` states are what the
gap sensor sees, so the remaining rows are exactly the controller, whatever
coil, sensor or delay dynamics the structure holds. The module's ``x, v`` are
then replaced by the projection of the body's motion onto the magnet axis.
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from ..model.closed_loop import LoopStructure, StateSpace
from ._car import N_LOADS, CarParameters, LinearCoils, LinearMagnets, car_equations, magnet_of_channel


def _blocks(mass_matrix: np.ndarray, axis_rows: np.ndarray, channels: np.ndarray) -> tuple | None:
    """The carriers that the accelerations couple, as (dof block, magnet block, channel block) per coordinate, or None
    for one block.

    The accelerations q'' are solved from ``M q'' = forces`` whose acceleration feedback couples the coordinates that
    one mass-matrix entry, one magnet or one channel joins: on a frame vehicle, the body and each frame (air springs
    couple positions and velocities, never accelerations). Solved block by block, the symbolic elimination costs the
    blocks' sizes cubed instead of the whole (a 32-magnet, 8-frame car's function: 10 s to 0.44 s); where the magnets
    all sit in one block (on the body, as the worksheet's) the function is the dense one, unchanged.
    """
    n_dof = mass_matrix.shape[0]
    parent = list(range(n_dof))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    def join(dofs) -> None:
        dofs = [int(d) for d in dofs]
        for d in dofs[1:]:
            parent[root(d)] = root(dofs[0])

    for i, j in zip(*np.nonzero(mass_matrix)):
        join((i, j))
    magnet_dofs = [np.flatnonzero(row) for row in axis_rows]
    for dofs in magnet_dofs:
        join(dofs)
    for row in channels:
        join([d for m in np.flatnonzero(row) for d in magnet_dofs[m]])
    roots = sorted({root(i) for i in range(n_dof)})
    if len({root(int(dofs[0])) for dofs in magnet_dofs if len(dofs)}) < 2 or any(len(dofs) == 0 for dofs in magnet_dofs):
        # the magnets all in one block: the saving is small, and the dense function keeps such cars' figures to the
        # last bit (a passive roll of its own, as in problems/vehicle.toml, moves its poles by 1e-16 when split off)
        return None
    block = {r: k for k, r in enumerate(roots)}
    dof_block = tuple(block[root(i)] for i in range(n_dof))
    magnet_block = tuple(dof_block[dofs[0]] for dofs in magnet_dofs)
    channel_block = tuple(magnet_block[int(np.flatnonzero(row)[0])] if np.any(row) else -1 for row in channels)
    return dof_block, magnet_block, channel_block


def _pattern(row_blocks: tuple, column_blocks: tuple) -> ca.Sparsity:
    rows, cols = zip(*[(i, j) for i, bi in enumerate(row_blocks) for j, bj in enumerate(column_blocks) if bi == bj] or [(0, 0)])
    return ca.Sparsity.triplet(len(row_blocks), len(column_blocks), list(rows), list(cols))


@cache
def coupled_vehicle_function(structure: LoopStructure, n_modules: int, n_dof: int, n_channels: int | None = None,
                             blocks: tuple | None = None, per_module: tuple[int, ...] | None = None) -> ca.Function:
    """CasADi Function ``coupled_vehicle(gains, loop, magnet, mass_matrix, axis_rows, passive_stiffness, passive_damping, load_rows,
    channels, passive_rail)`` -> A, B, C, D.

    The controller is a set of *channels*, each the one loop's controller with its own gains (column j of
    the 4 x n_channels ``gains``) on one combination of the modules: row j of ``channels`` (n_channels x
    n_modules). Channel j sees the gap, velocity, acceleration and guideway of its combination, w_j . x,
    and its ampere-turn command is spread back over the modules by the same row (the allocation is the
    transpose). The worksheet's decentralized controller is ``channels = I``, identical gains; a modal
    controller (controller.structure = "modal") has one orthonormal row per actuated rigid-body mode.

    magnet (n_modules x 2) = [Kz_i, KIc_i] of each module (its share of the linearized magnet);
    mass_matrix is the (n_dof x n_dof) generalized mass; axis_rows (n_modules x n_dof)
    project the body coordinates q onto each magnet axis; passive_stiffness and
    passive_damping (n_dof x n_dof) with passive_rail (n_dof x n_modules) are the generalized
    passive forces -K q + R g - C q' (the magnets' fringing-field spring on the magnet-to-rail
    misalignment, and eddy-current damping, across their rails: see :class:`~maglev_opt.vehicle.VehicleBody`);
    load_rows (n_dof x n_loads) map the external loads to generalized forces.

    States (q, q', controller states of each channel). Inputs (loads..., g_1..g_n).
    Outputs (q, gap_error_i, coil_i, sc_i, q''): coil_i the module's control-coil ampere-turns, sc_i its
    superconducting (integral) share, both summed over the channels.

    A normal-conducting magnet (``structure.normal_conducting``; ``loop`` then holds its coil's parameters): the states
    end with each magnet's flux state, coil_i is the magnet's whole current's swing, sc_i the integrator's share of its
    command, and the outputs end with each magnet's voltage_i, flux_density_i and current_rate_i (:class:`LinearCoils`).

    ``blocks`` (from :func:`_blocks`): mass_matrix, axis_rows and channels are then block-sparse inputs, one block per
    carrier group, and the accelerations are eliminated block by block.
    """
    n_ch = n_modules if n_channels is None else n_channels
    gains, loop = ca.SX.sym("gains", 4, n_ch), ca.SX.sym("loop", structure.n_loop)
    magnet = ca.SX.sym("magnet", n_modules, 2)
    if blocks is None:
        M = ca.SX.sym("mass_matrix", n_dof, n_dof)
        J = ca.SX.sym("axis_rows", n_modules, n_dof)
        Wc = ca.SX.sym("channels", n_ch, n_modules)
    else:
        dof_block, magnet_block, channel_block = blocks
        M = ca.SX.sym("mass_matrix", _pattern(dof_block, dof_block))
        J = ca.SX.sym("axis_rows", _pattern(magnet_block, dof_block))
        Wc = ca.SX.sym("channels", _pattern(channel_block, magnet_block))
    Kp = ca.SX.sym("passive_stiffness", n_dof, n_dof)
    Cp = ca.SX.sym("passive_damping", n_dof, n_dof)
    L = ca.SX.sym("load_rows", n_dof, N_LOADS)
    Rp = ca.SX.sym("passive_rail", n_dof, n_modules)
    magnets = LinearCoils(magnet, loop[3:]) if structure.normal_conducting else LinearMagnets(magnet)
    car = car_equations(structure, CarParameters(gains, loop, M, J, Wc, Kp, Cp, L, Rp), magnets, n_modules, n_dof, n_ch, per_module)
    s = car.signals
    outputs = [s["q"], s["gap_errors"], s.get("current", s["coil_command"]), s["sc"], car.W]
    if structure.normal_conducting:
        outputs += [s["voltage"], s["flux_density"], s["current_rate"]]
    xdot, out = car.explicit(car.xdot, ca.vertcat(*outputs))
    X, U = car.X, car.U
    mats = [ca.jacobian(xdot, X), ca.jacobian(xdot, U), ca.jacobian(out, X), ca.jacobian(out, U)]
    mats = [ca.substitute(Mx, ca.vertcat(X, U), ca.SX.zeros(X.numel() + U.numel())) for Mx in mats]
    return ca.Function("coupled_vehicle", [gains, loop, magnet, M, J, Kp, Cp, L, Wc, Rp], mats,
                       ["gains", "loop", "magnet", "mass_matrix", "axis_rows", "passive_stiffness", "passive_damping", "load_rows",
                        "channels", "passive_rail"], ["A", "B", "C", "D"])


def coupled_vehicle(structure: LoopStructure, gains, loop, magnet, mass_matrix, axis_rows, passive_stiffness, passive_damping, load_rows,
                    dof_names: tuple[str, ...], load_names: tuple[str, ...], channels=None,
                    channel_names: tuple[str, ...] | None = None, *, passive_rail) -> StateSpace:
    """Numeric coupled vehicle with named signals (SI).

    ``gains`` is one [Ka, Kv, Ki, Kf] for every channel, or one row per channel; ``channels`` defaults to
    one per module (decentralized), and ``channel_names`` to 1..n (the controller states' suffixes).
    ``passive_rail`` (n_dof x n_modules, required: the spring acts across the rail, never on inertial space)
    is the generalized passive force per unit rail displacement g_i (``VehicleBody.passive_rail``). ``magnet`` is
    one [Kz, KIc] for every module or one row per module (``VehicleBody.magnets``).
    """
    axis_rows = np.atleast_2d(axis_rows)
    n_modules, n_dof = axis_rows.shape
    channels = np.eye(n_modules) if channels is None else np.atleast_2d(np.asarray(channels, dtype=float))
    n_ch = channels.shape[0]
    gains = np.asarray(gains, dtype=float)
    per_channel = np.tile(gains, (n_ch, 1)) if gains.ndim == 1 else gains
    mass_matrix = np.asarray(mass_matrix, dtype=float)
    blocks = _blocks(mass_matrix, axis_rows, channels)
    per_module = magnet_of_channel(channels) if structure.normal_conducting else None
    f = coupled_vehicle_function(structure, n_modules, n_dof, n_ch, blocks, per_module)
    magnet = np.asarray(magnet, dtype=float)
    magnet = np.tile(magnet, (n_modules, 1)) if magnet.ndim == 1 else magnet.reshape(n_modules, 2)
    sparse = [np.asarray(X, dtype=float) for X in (mass_matrix, axis_rows, channels)]
    if blocks is not None:
        # the blocks are these matrices' own nonzero pattern (or a superset of it): projecting drops only zeros
        sparse = [ca.project(ca.DM(X), f.sparsity_in(name)) for X, name in zip(sparse, ("mass_matrix", "axis_rows", "channels"))]
    args = [np.asarray(a, dtype=float) for a in (loop, magnet)]
    args += [sparse[0], sparse[1]] + [np.asarray(a, dtype=float) for a in (passive_stiffness, passive_damping, load_rows)]
    rail = np.asarray(passive_rail, dtype=float).reshape(n_dof, n_modules)
    A, B, C, D = (np.array(Mx, dtype=float) for Mx in f(per_channel.T, *args, sparse[2], rail))
    ctrl = structure.state_names[2:]
    names = channel_names or tuple(str(i + 1) for i in range(n_ch))
    modules = range(1, n_modules + 1)
    states = dof_names + tuple(f"d{d}" for d in dof_names) + tuple(f"{s}_{c}" for c in names for s in ctrl)
    inputs = load_names + tuple(f"g{i}" for i in modules)
    outputs = (dof_names + tuple(f"gap_error_{i}" for i in modules) + tuple(f"coil_{i}" for i in modules)
               + tuple(f"sc_{i}" for i in modules) + tuple(f"dd{d}" for d in dof_names))
    if structure.normal_conducting:
        if per_module is None:  # the magnets' flux states after every channel's controller
            states = states[:2 * len(dof_names)] + tuple(f"{s}_{c}" for c in names for s in structure.controller.state_names[2:])
            states += tuple(f"flux_{i}" for i in modules)
        else:  # each channel's (its magnet's) in the module loop's order
            states = states[:2 * len(dof_names)] + tuple(
                f"{s}_{c}" if s != "flux" else f"flux_{per_module[j] + 1}" for j, c in enumerate(names) for s in ctrl)
        outputs += tuple(f"{kind}_{i}" for kind in ("voltage", "flux_density", "current_rate") for i in modules)
    return StateSpace(A, B, C, D, states, inputs, outputs)
