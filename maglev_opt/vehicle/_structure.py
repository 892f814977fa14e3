"""The coupled vehicle's structure: the module-current combinations the body feels, those it does not, and a blockwise certificate.

The 12 module controllers are identical and each sees only the projection of the
body motion onto its own magnet axis (rows J_i of the axis matrix J). In module
coordinates V = [U | N] (U spans range(J), N its orthogonal complement, the 8
combinations whose forces cancel on the body) the loop splits exactly into

* the body with the controllers of the U combinations (10 + 4 n_c states), and
* one copy of the bare controller per N combination, driven only by the guideway.

Each N copy holds one integrator (x3) whose rate is Ki e_c and which feeds nothing
the body feels: eigenvalue 0, the force-free (marginal) modes. The certificate is
on the quotient by them; the blocks are certified one by one by the certificate
machinery, and their coupling in floating point is compared with what the block
certificates provably tolerate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.closed_loop import StateSpace


@dataclass(frozen=True)
class ForceFreeSplit:
    """Orthogonal coordinates x = T z separating the body block, the force-free controller blocks and their integrators."""

    T: np.ndarray
    body_block: np.ndarray  # indices into z of the block coupled to the body
    free_blocks: tuple[np.ndarray, ...]  # one per force-free combination: its controller states except the integrator
    integrators: np.ndarray  # indices into z of the force-free integrator combinations (eigenvalue 0)
    combinations: np.ndarray  # (12, 8): the force-free module combinations N

    @property
    def internal(self) -> np.ndarray:
        """(n, k) orthonormal basis of the marginal modes in the original coordinates (A @ internal = 0)."""
        return self.T[:, self.integrators]

    @property
    def kept(self) -> np.ndarray:
        """Indices into z of the quotient: everything but the force-free integrators."""
        return np.concatenate([self.body_block, *self.free_blocks]) if self.free_blocks else self.body_block


def force_free_split(axis_rows: np.ndarray, n_body_states: int, n_controller: int, integrator: int = 0,
                     direction: np.ndarray | None = None) -> ForceFreeSplit:
    """The split for modules whose controllers (``n_controller`` states each, contiguous) follow ``n_body_states`` body states.

    ``direction`` (n_controller): a module's states along its marginal mode, where it is not the integrator state alone
    (a normal-conducting magnet's flux follows its integrator's command, phi = Kf x3 at rest); the module's block is
    then an orthonormal basis whose ``integrator``-th column is that direction (default: the integrator's unit vector).
    """
    n_modules = axis_rows.shape[0]
    U, sv, _ = np.linalg.svd(axis_rows, full_matrices=True)
    rank = int(np.sum(sv > 1e-9 * sv[0]))
    V = U  # columns: range(J) first, then its complement (forces that cancel on the body)
    n = n_body_states + n_modules * n_controller
    T = np.zeros((n, n))
    T[:n_body_states, :n_body_states] = np.eye(n_body_states)
    Q = np.eye(n_controller)
    if direction is not None:
        d = np.asarray(direction, dtype=float)
        Q, _ = np.linalg.qr(np.column_stack([d, np.eye(n_controller)]))
        Q = Q * np.sign(Q[:, 0] @ d)  # the first column +d / |d|
        Q = np.roll(Q, integrator, axis=1)
    T[n_body_states:, n_body_states:] = np.kron(V, Q)

    def states(k):
        return n_body_states + k * n_controller + np.arange(n_controller)

    body = np.concatenate([np.arange(n_body_states)] + [states(k) for k in range(rank)])
    others = [np.delete(states(k), integrator) for k in range(rank, n_modules)]
    free = tuple(b for b in others if b.size)
    integrators = np.array([states(k)[integrator] for k in range(rank, n_modules)], dtype=int)
    return ForceFreeSplit(T, body, free, integrators, V[:, rank:])


def quotient(system: StateSpace, split: ForceFreeSplit) -> StateSpace:
    """The loop on the quotient by the marginal modes, with the outputs that do not see them.

    Exact for every output with C @ internal = 0 (gaps, body motions, control-coil currents):
    span(internal) is A-invariant with A @ internal = 0, so the remaining coordinates evolve on their own.
    """
    T, keep = split.T, split.kept
    blind = np.linalg.norm(system.C @ split.internal, axis=1) <= 1e-9 * np.maximum(np.linalg.norm(system.C, axis=1), 1e-300)
    rows = np.flatnonzero(blind)
    Tk = T[:, keep]
    return StateSpace(Tk.T @ system.A @ Tk, Tk.T @ system.B, system.C[rows] @ Tk, system.D[rows],
                      tuple(f"z{i}" for i in keep), system.input_names, tuple(system.output_names[i] for i in rows))


def marginal_modes(system: StateSpace, split: ForceFreeSplit, groups: dict[str, tuple[str, ...]]) -> dict:
    """How the marginal modes show: which outputs see them, and how fast they drift under a guideway shape no rigid motion matches.

    The drift scenario is a constant unit gap offset under module 1 alone: the quotient settles
    (it is Hurwitz when certified), the module-1 gap keeps a steady error and the force-free
    integrators ramp at a constant rate, the modules' controllers pulling against each other.
    """
    N = split.internal
    seen = {}
    for label, names in groups.items():
        idx = [system.output_names.index(o) for o in names if o in system.output_names]
        seen[label] = bool(idx) and float(np.abs(system.C[idx] @ N).max()) > 1e-9 * max(float(np.abs(system.C[idx]).max()), 1e-300)
    out = {"count": int(N.shape[1]), "eigenvalue": 0.0, "residual": float(np.linalg.norm(system.A @ N) / max(np.linalg.norm(system.A), 1.0)),
           "seen_in": seen}
    q = quotient(system, split)
    u = np.zeros(len(system.input_names))
    u[system.input_names.index("g1")] = 1.0
    try:
        z_ss = np.linalg.solve(q.A, -q.B @ u)
    except np.linalg.LinAlgError:
        return out
    x_ss = split.T[:, split.kept] @ z_ss
    rate = N.T @ (system.A @ x_ss + system.B @ u)  # the integrators' coordinates grow at this rate
    y_rate = system.C @ (N @ rate)
    sc = [i for i, o in enumerate(system.output_names) if o.startswith("sc_")]
    gap = system.output_names.index("gap_error_1")
    out["drift_offset_module_1"] = {
        "steady_gap_error_1_per_offset": float(q.C[q.output_names.index("gap_error_1")] @ z_ss + q.D[q.output_names.index("gap_error_1")] @ u)
        if "gap_error_1" in q.output_names else float(system.C[gap] @ x_ss + system.D[gap] @ u),
        "sc_ampere_turn_rate_per_offset": [float(y_rate[i]) for i in sc],
    }
    return out
