"""The modal controller (controller.structure = "modal"): one PI loop per rigid-body mode the magnets actuate.

The decentralized controller runs 12 identical module loops. On a rigid body with
rank(J) = 4 actuated coordinates that leaves 12 - 4 = 8 module combinations whose
forces cancel on the body: their superconducting integrators see a gap error no
force can remove (any guideway irregularity that is not rigid-body shaped) and
drift for ever (:mod:`._drift`). The modal controller (decoupling control, as in
He, Li and Cui, Math. Probl. Eng. 2015) instead

* measures each actuated mode k through the unit module combination
  w_k = J[:, k] / |J[:, k]| (orthonormalized within a coupled block): the
  combination w_k . gap is |J[:, k]| times the mode's coordinate;
* runs the one loop's controller on it, with gains of its own;
* allocates its ampere-turn command back to the modules along the same w_k.

The channels' rows are orthonormal and span range(J), so the force-free
combinations get no command and carry no integrator: the full coupled loop has no
marginal mode, and it is certified as it is, with no quotient. Each channel's loop
is the problem's module loop with its mass scaled by the mode's factor
(:mod:`._modes`), which is what its tuner poses (:class:`~maglev_opt.design.tuning.Tuner`
with ``channel=``). The sway channel's passive coupling to roll and every mode's
eddy-current damping are not in those factors: the vehicle stage's exact check of
the full coupled loop is where they count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.magnet import OperatingPoint
from ._geometry import DOF_NAMES, vehicle_body
from ._modes import MODE_NAMES, TuningMode, modal_decomposition, tuning_modes


@dataclass(frozen=True)
class ModalChannel:
    """One channel of the modal controller: the module combination it measures and drives, and its mode's factors."""

    name: str  # the rigid-body mode (heave, sway, pitch, yaw, ...)
    row: np.ndarray  # (n_modules,) unit module combination; the rows of all channels are orthonormal
    mode: TuningMode  # the mode as the tuner's model set takes it
    plant: OperatingPoint  # the channel's nominal loop: the problem's plant as this mode's modules see it

    def to_dict(self) -> dict:
        return {"name": self.name, "row": [float(v) for v in self.row], "mass_factor": self.mode.mass_factor,
                "passive_stiffness": self.mode.passive_stiffness, "load_scale": self.mode.load_scale,
                "plant": {"mass": self.plant.mass, "stiffness": self.plant.stiffness, "current_gain": self.plant.current_gain}}


def channel_plant(plant: OperatingPoint, mode: TuningMode) -> OperatingPoint:
    """The nominal model of :func:`~maglev_opt.model.uncertainty.mode_models` as an operating point (the tuner's convention)."""
    g = mode.load_scale if mode.load_scale > 0 else 1.0
    return OperatingPoint(plant.mass * mode.mass_factor / g, plant.stiffness * (1.0 - mode.passive_stiffness) / g,
                          plant.current_gain / g, plant.derivation)


def lead_channel(channels) -> int:
    """Index of the channel whose numbers stand for a modal design at the top level: heave (the loop the gust and the
    uniform guideway reach, the one the worksheet designs), else the first."""
    return next((i for i, ch in enumerate(channels) if ch.name == "heave"), 0)


def modal_channels(problem) -> tuple[ModalChannel, ...]:
    """The modal controller's channels for a physics-mode problem, in DOF order (heave, sway, ..., yaw).

    Raises
    ------
    ValueError
        In worksheet mode (eq. 29-32 have no coupled body to take modes of); the stages never ask
        there (:func:`~maglev_opt.schema.controller.controller_structure` is decentralized).
    """
    if problem.mode == "worksheet":
        raise ValueError("a modal controller needs the coupled rigid body (physics mode)")
    from ..model.loop_model import loop_model

    plant = loop_model(problem).plant
    body = vehicle_body(problem, plant)
    dec = modal_decomposition(body, plant.mass, plant.stiffness)
    modes = {m.name: m for m in tuning_modes(problem)}
    J = body.geometry.axis_rows
    out = []
    for block in dec.blocks:
        basis = []
        for k in block.dofs:
            name = MODE_NAMES[DOF_NAMES[k]]
            if name not in modes:
                continue  # not actuated (roll on this geometry): no channel
            w = J[:, k].copy()
            for b in basis:  # Gram-Schmidt within the block (blocks are orthogonal to each other already)
                w -= (b @ w) * b
            w /= np.linalg.norm(w)
            basis.append(w)
            out.append(ModalChannel(name, w, modes[name], channel_plant(plant, modes[name])))
    rows = np.array([c.row for c in out])
    # The channels must span exactly the actuated combinations range(J): no force-free combination is driven.
    if rows.shape[0] != np.linalg.matrix_rank(J) or not np.allclose(rows @ rows.T, np.eye(rows.shape[0]), atol=1e-12):
        raise ValueError(f"the modal channels ({rows.shape[0]}) do not form an orthonormal basis of the "
                         f"{np.linalg.matrix_rank(J)} actuated module combinations")
    return tuple(out)


def channel_matrix(channels: tuple[ModalChannel, ...]) -> np.ndarray:
    """(n_channels, n_modules): the measurement rows; their transpose is the allocation."""
    return np.array([c.row for c in channels])
