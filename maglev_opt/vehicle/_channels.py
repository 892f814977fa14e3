"""The controller as a set of channels: what each loop measures, what it drives, and the plant it closes.

A channel runs the one loop's controller (gains Ka, Kv, Ki, Kf) on module combinations of the gaps
(its ``rows``) and allocates its ampere-turn command back to the modules along the same rows. Every
controller the tool builds is a list of channels, and every stage (tune, certify, vehicle, export,
sweep, report) loops over them with one code path:

* **decentralized**: one channel, ``module``, whose rows are the identity: each module runs the module
  loop on its own gap, all with the same gains. It is tuned once, against the module loop and, in
  physics mode, every vehicle mode in one model set (a shared design must hold them all).
* **modal** (decoupling control, as in He, Li and Cui, Math. Probl. Eng. 2015): one channel per
  actuated rigid-body mode k, measuring the unit combination w_k = J[:, k] / |J[:, k]| (orthonormalized
  within a coupled block), so w_k . gap is |J[:, k]| times the mode's coordinate. Its loop is the module
  loop with the mass scaled by the mode's factor (:mod:`._modes`), tuned against that mode's model set.

On a rigid body with rank(J) = 4 actuated coordinates, the decentralized channel also drives the
12 - 4 = 8 module combinations whose forces cancel on the body: their superconducting integrators see a
gap error no force can remove and drift for ever (:mod:`._drift`). The modal channels' rows are
orthonormal and span range(J), so the force-free combinations get no command and carry no integrator.
Which case a controller is follows from its rows (:meth:`Controller.drives_force_free`), never from a
flag. The sway channel's passive coupling to roll and every mode's eddy-current damping are not in the
channels' factors: the vehicle stage's exact check of the full coupled loop is where they count.
"""

from __future__ import annotations

import numpy as np

from ..model.channels import GAIN_NAMES, Channel, Controller, channel_plant, lead_channel
from ..model.magnet import OperatingPoint
from ..schema._layout import vehicle_layout
from ._geometry import vehicle_body
from ._modes import decompose_modes, tuning_modes

__all__ = ["GAIN_NAMES", "Channel", "Controller", "channel_plant", "channel_set", "lead_channel"]

def channel_set(problem, *, structure: str | None = None) -> Controller:
    """The problem's controller, without gains: the one place that reads ``controller.structure``.

    Worksheet mode is always decentralized (eq. 29-32 drive the body from 12 identical module loops and the body
    never acts back: there are no coupled modes to control; :func:`~maglev_opt.schema.controller.controller_structure`).

    Parameters
    ----------
    problem
        A validated problem.
    structure
        ``"decentralized"`` or ``"modal"`` to build that structure instead of the problem's (``run`` shows the
        module loop's closed form on every module beside a modal design).
    """
    from ..model.loop_model import loop_model
    from ..schema.controller import controller_structure

    plant = loop_model(problem).plant
    if (structure or controller_structure(problem)) == "modal":
        return Controller("modal", _rigid_body_channels(problem, plant))
    n_magnets = vehicle_layout(problem, plant.mass, plant.gap).n_magnets
    return Controller("decentralized", (Channel("module", np.eye(n_magnets), plant, None, tuning_modes(problem)),))


def _rigid_body_channels(problem, plant: OperatingPoint) -> tuple[Channel, ...]:
    """One channel per actuated rigid-body mode, in DOF order (heave, sway, ..., yaw), rows orthonormal spanning range(J)."""
    body = vehicle_body(problem, plant)
    dec = decompose_modes(body, plant.mass, plant.stiffness)
    modes = {m.name: m for m in tuning_modes(problem)}
    J = body.geometry.axis_rows
    out = []
    for block in dec.blocks:
        basis = []
        for k in block.dofs:
            name = body.layout.mode_name(k)
            if name not in modes:
                continue  # not actuated (roll on this geometry): no channel
            w = J[:, k].copy()
            for b in basis:  # Gram-Schmidt within the block (blocks are orthogonal to each other already)
                w -= (b @ w) * b
            if np.linalg.norm(w) <= 1e-9 * np.linalg.norm(J[:, k]):
                continue  # the modules move it only together with the motions before it: no combination of its own
            w /= np.linalg.norm(w)
            basis.append(w)
            out.append(Channel(name, w[None, :], channel_plant(plant, modes[name]), modes[name]))
    rows = np.vstack([c.rows for c in out])
    # The channels must span exactly the actuated combinations range(J): no force-free combination is driven.
    if rows.shape[0] != np.linalg.matrix_rank(J) or not np.allclose(rows @ rows.T, np.eye(rows.shape[0]), atol=1e-12):
        raise ValueError(f"the modal channels ({rows.shape[0]}) do not form an orthonormal basis of the "
                         f"{np.linalg.matrix_rank(J)} actuated module combinations")
    return tuple(out)
