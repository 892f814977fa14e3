"""The coupled vehicle loop split into modal loops: identical module loops on a rigid body decouple exactly.

Every module runs the same controller on the projection x_i = J_i q of the body
motion onto its magnet axis, and pushes the body with J_i^T F_i. Group the body
coordinates into blocks that nothing couples (mass matrix, J^T J, the passive
spring and damper all block diagonal) and take, for each block B, an orthonormal
basis U_B of the module combinations range(J[:, B]). Because range(J[:, B]) is
orthogonal to range(J[:, B']) (J^T J is block diagonal), the combinations
c~_B = U_B^T c of the module controllers see only block B's motion, and block B
feels only them: the loop is *exactly* the union of

* one small coupled loop per block (its body coordinates, r_B = rank J[:, B]
  "modal modules" with axis rows U_B^T J[:, B], the same controller), and
* 12 - rank(J) copies of the bare controller on the force-free combinations
  (their integrators are the marginal modes of :mod:`._structure`).

A block with one actuated coordinate k and no passive coupling is the module loop
with its mass scaled: M_kk / (J^T J)_kk per module, i.e. ``mass_factor`` =
n M_kk / ((J^T J)_kk m) of the problem's (whole-car) loop of mass m; the passive
spring across the rails changes its stiffness by ``stiffness_factor``. Those two
factors are what the tuner imposes; the passive damping and the sway-roll coupling
through the fringing field are not factors of the module loop, and are left to the
vehicle stage's exact check of the full coupled loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.channels import TuningMode
from ..model.closed_loop import LoopStructure, StateSpace, closed_loop_function
from ..schema._layout import weighted_gram
from ._coupled import coupled_vehicle
from ._geometry import VehicleBody, vehicle_body


@dataclass(frozen=True)
class ModalBlock:
    """Body coordinates that couple only among themselves, with the module combinations that drive them."""

    dofs: tuple[int, ...]  # indices into the body's dof_names
    name: str  # the motions, "heave and pitch"
    basis: np.ndarray  # (n_modules, r) orthonormal module combinations spanning range(J[:, dofs])
    axis_rows: np.ndarray  # (r, len(dofs)) = basis.T @ J[:, dofs]
    mass_matrix: np.ndarray
    passive_stiffness: np.ndarray
    passive_damping: np.ndarray
    passive_rail: np.ndarray  # (len(dofs), r): the spring's pull toward the rail, per unit rail displacement on each combination
    magnets: np.ndarray  # (r, 2): [Kz, KIc] of each combination (exact for identical magnets)
    motions: tuple[str, ...] = ()  # each coordinate's mode name ("heave", "f1_heave"), in ``dofs`` order


def motions_name(motions) -> str:
    """A block's motions as read: "heave and pitch"; on frames "heave and pitch of the body and of frames f1, f2, f3, f4"
    when every carrier moves alike, else the list, commas and a last "and"."""
    motions = list(motions)

    def listed(items):
        return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]

    by_carrier: dict = {}
    for m in motions:
        carrier, _, what = m.rpartition("_")
        by_carrier.setdefault(carrier, []).append(what)
    kinds = {tuple(v) for v in by_carrier.values()}
    if len(kinds) == 1:
        what = listed(list(next(iter(kinds))))
        frames = [c for c in by_carrier if c]
        if not frames:
            return what
        body = "the body and of " if "" in by_carrier else ""
        return f"{what} of {body}frame{'s' if len(frames) > 1 else ''} {listed(frames)}"
    return listed(motions)


@dataclass(frozen=True)
class VehicleMode:
    """One actuated rigid-body mode as the module loop sees it: the problem's loop with mass and stiffness scaled."""

    name: str
    mass_factor: float  # modal mass per module over the module's share of the car
    stiffness_factor: float  # (magnet stiffness - passive spring) / magnet stiffness, per module
    passive_damping: float  # N s/m per module-equivalent, not in the factors (eddy currents; stabilizing)
    coupled_to: tuple[str, ...]  # passive coupling to unactuated modes, not in the factors

    @property
    def exact_factors(self) -> bool:
        """True when the mode *is* the module loop at these factors (no passive damping or coupling left out)."""
        return self.passive_damping == 0.0 and not self.coupled_to

    def to_dict(self) -> dict:
        return {"name": self.name, "mass_factor": self.mass_factor, "stiffness_factor": self.stiffness_factor,
                "passive_damping": self.passive_damping, "coupled_to": list(self.coupled_to), "exact_factors": self.exact_factors}


@dataclass(frozen=True)
class ModalDecomposition:
    """The exact modal split of a coupled vehicle (see the module docstring)."""

    body: VehicleBody
    blocks: tuple[ModalBlock, ...]
    force_free: np.ndarray  # (n_modules, n_modules - rank J): module combinations whose forces cancel on the body
    modes: tuple[VehicleMode, ...]  # actuated modes, in DOF order
    exact: bool = True  # False when the magnets differ: each combination then takes their weighted mean (block_loop)

    def block_loop(self, structure: LoopStructure, gains, loop, block: ModalBlock) -> StateSpace:
        """The coupled loop of one block (r_B modal modules); states (q_B, q_B', modal controllers).

        ``gains``: one [Ka, Kv, Ki, Kf] (the decentralized controller, the same on every combination) or one per
        modal module (a modal controller's channels in this block)."""
        names = tuple(self.body.dof_names[k] for k in block.dofs)
        loads = self.body.load_rows[list(block.dofs)]
        return coupled_vehicle(structure, gains, loop, block.magnets, block.mass_matrix, block.axis_rows,
                               block.passive_stiffness, block.passive_damping, loads, names, ("Fz", "Fy"),
                               passive_rail=block.passive_rail)

    def transformation(self, structure: LoopStructure) -> tuple[np.ndarray, list[np.ndarray]]:
        """Orthogonal T (x = T z) from block coordinates to the coupled loop's states, and each block's indices in z.

        z holds, block after block, (q_B, q_B', modal controller states), then the force-free controller copies.
        """
        n_c = structure.n_states - 2
        n_dof = len(self.body.dof_names)
        n_modules = self.force_free.shape[0]
        n = 2 * n_dof + n_modules * n_c
        T = np.zeros((n, n))
        col, where = 0, []
        eye = np.eye(n_c)

        def controllers(combinations, start):
            # Column j*n_c + s of the block: state s of combination j, i.e. sum_i U[i, j] c_i,s.
            cols = np.kron(combinations, eye)
            T[2 * n_dof:, start:start + cols.shape[1]] = cols
            return cols.shape[1]

        for block in self.blocks:
            start = col
            for k in block.dofs:
                T[k, col] = 1.0
                col += 1
            for k in block.dofs:
                T[n_dof + k, col] = 1.0
                col += 1
            col += controllers(block.basis, col)
            where.append(np.arange(start, col))
        for j in range(self.force_free.shape[1]):
            start = col
            col += controllers(self.force_free[:, j:j + 1], col)
            where.append(np.arange(start, col))
        return T, where

    def eigenvalues(self, structure: LoopStructure, gains, loop) -> np.ndarray:
        """The union of the modal loops' eigenvalues: every block loop and every force-free controller copy."""
        parts = [self.block_loop(structure, gains, loop, b).poles for b in self.blocks]
        parts += [bare_controller(structure, gains, loop)] * self.force_free.shape[1]
        return np.concatenate(parts)

    def to_dict(self) -> dict:
        return {"modes": [m.to_dict() for m in self.modes], "blocks": [b.name for b in self.blocks],
                "force_free_combinations": int(self.force_free.shape[1])}


def bare_controller(structure: LoopStructure, gains, loop) -> np.ndarray:
    """Eigenvalues of one module controller on a combination no body motion reaches (gap and acceleration inputs zero)."""
    # The one loop description on a unit mass with no magnet: its rows past (x, v) are the controller.
    A = np.array(closed_loop_function(structure)(gains, [1.0, 0.0, 0.0], loop)[0], dtype=float)
    return np.linalg.eigvals(A[2:, 2:])


def _blocks_of(coupling: np.ndarray) -> list[tuple[int, ...]]:
    """Connected components of the coordinates' coupling graph."""
    n = coupling.shape[0]
    seen, out = set(), []
    for start in range(n):
        if start in seen:
            continue
        stack, comp = [start], set()
        while stack:
            a = stack.pop()
            if a in comp:
                continue
            comp.add(a)
            stack += [b for b in range(n) if coupling[a, b] and b not in comp]
        seen |= comp
        out.append(tuple(sorted(comp)))
    return out


def _coupled(X: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    d = np.sqrt(np.abs(np.diag(X)))
    scale = np.maximum(np.outer(d, d), rtol * max(float(np.abs(X).max()), 1e-300))
    return np.abs(X) > rtol * scale


def decompose_modes(body: VehicleBody, loop_mass: float, loop_stiffness: float) -> ModalDecomposition:
    """Split the coupled vehicle of ``body`` into its modal loops (exact), and the tuner's factors of each actuated mode.

    Parameters
    ----------
    body
        The rigid body and its magnets (:func:`~maglev_opt.vehicle.vehicle_body`).
    loop_mass, loop_stiffness
        The problem's loop (the car on one loop: plant mass and Kz), the reference of the factors.
    """
    J = body.geometry.axis_rows
    n_modules = body.layout.n_lifting  # the problem's loop is the lifting modules together: each is 1/n of it
    JJ = J.T @ J
    # The magnets' forces weigh each module by its share of the loop (exactly 1 for identical magnets): the modes'
    # factors are per module-equivalent of current gain, and their stiffness carries each magnet's own.
    JI, JK = weighted_gram(J, body.current_shares), weighted_gram(J, body.stiffness_shares)
    identical = bool(np.all(body.magnets == body.magnets[0]))
    coupling = (_coupled(body.mass_matrix) | _coupled(JJ) | _coupled(JI) | _coupled(JK) | _coupled(body.passive_stiffness)
                | _coupled(body.passive_damping))
    blocks, modes = [], []
    U, sv, _ = np.linalg.svd(J, full_matrices=True)
    rank = int(np.sum(sv > 1e-9 * sv[0]))
    for dofs in _blocks_of(coupling):
        idx = list(dofs)
        Jb = J[:, idx]
        Ub, sb, _ = np.linalg.svd(Jb, full_matrices=False)
        r = int(np.sum(sb > 1e-9 * sv[0])) if sb.size else 0
        basis = Ub[:, :r]
        sub = np.ix_(idx, idx)
        # The rail on the block's combinations (its inputs g~ = basis^T g): exact for rail shapes in their span.
        # Each combination's magnet: the modules' own where they are identical (exact), else the combination's
        # weighted mean, which leaves the cross terms between combinations out (the coupled check holds them).
        magnets = (np.tile(body.magnets[0], (r, 1)) if identical else
                   np.column_stack([np.sum(basis**2 * body.magnets[:, [0]], axis=0), np.sum(basis**2 * body.magnets[:, [1]], axis=0)]))
        motions = tuple(body.layout.mode_name(k) for k in dofs)
        block = ModalBlock(dofs, motions_name(motions), basis, basis.T @ Jb, body.mass_matrix[sub], body.passive_stiffness[sub],
                           body.passive_damping[sub], body.passive_rail[idx] @ basis, magnets, motions)
        blocks.append(block)
        actuated = [k for k in dofs if JJ[k, k] > 1e-18 * sv[0] ** 2]
        for k in actuated:
            others = tuple(body.layout.mode_name(j) for j in dofs if j != k)
            per_module = JI[k, k]  # sum_i share_i J_ik^2: the mode's modal mass is spread over that many module-equivalents
            modes.append(VehicleMode(
                body.layout.mode_name(k),
                float(n_modules * body.mass_matrix[k, k] / (per_module * loop_mass)),
                float(JK[k, k] / per_module - n_modules * body.passive_stiffness[k, k] / (per_module * loop_stiffness)),
                float(body.passive_damping[k, k] / per_module), others))
    force_free = U[:, rank:]
    order = {body.layout.mode_name(k): k for k in range(len(body.dof_names))}
    modes.sort(key=lambda m: order[m.name])
    return ModalDecomposition(body, tuple(blocks), force_free, tuple(modes), identical)


def tuning_modes(problem) -> tuple[TuningMode, ...]:
    """Every actuated vehicle mode for the tuner's model set; none in worksheet mode.

    In worksheet mode eq. 29-32 drive the body from the modules and never back, so every module
    sees the problem's own loop (factor 1) whatever the body does. The gust on the car reaches a
    mode through its generalized force: per unit of module displacement, the mode's loop feels
    n L_k / (J^T J)_kk times it in the module displacement (heave: 1/cos(cant)), with the module
    displacement x_i = J_ik q_k the same at every module only in heave; the gust's limits are
    imposed on a mode only there, exactly. The guideway scenarios reach each module at its own
    time and are checked on the coupled vehicle.
    """
    if problem.mode == "worksheet":
        return ()
    from ..model.loop_model import loop_model

    plant = loop_model(problem).plant
    body = vehicle_body(problem, plant)
    dec = decompose_modes(body, plant.mass, plant.stiffness)
    J = body.geometry.axis_rows
    out = []
    for m in dec.modes:
        k = next(i for i in range(len(body.dof_names)) if body.layout.mode_name(i) == m.name)
        column = J[:, k]
        uniform = bool(np.allclose(column, column[0]) and column[0] != 0 and not m.coupled_to
                       and np.all(body.current_shares == 1.0))
        scale = float(body.load_rows[k, 0] * body.layout.n_lifting / float(column @ column) * column[0]) if uniform else 0.0
        out.append(TuningMode(m.name, m.mass_factor, 1.0 - m.stiffness_factor, scale, ("gust",) if scale > 0 else ()))
    return tuple(out)
