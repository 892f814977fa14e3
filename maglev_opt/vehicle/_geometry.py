"""Where the 12 magnet modules sit and how the body's motion projects onto each magnet's axis."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_MODULES = 12
#: Body degrees of freedom of the coupled model, in state order.
DOF_NAMES = ("z", "y", "phi", "theta", "psi")


@dataclass(frozen=True)
class ModuleLayout:
    """The worksheet's module arrangement (section 3, Fig. 7) from its three lever arms.

    Modules come in left/right pairs at the same longitudinal station. ``side``
    is the sign of the worksheet's sway sum, (-1)^i for module i = 1..12.
    """

    pitch_arms: np.ndarray  # worksheet eq. 31 lever arms L_theta
    yaw_arms: np.ndarray  # worksheet eq. 32 lever arms L_psi
    side: np.ndarray  # +-1, eq. 30

    @property
    def station(self) -> np.ndarray:
        """Longitudinal position X_i of each module (forward positive); the pitch arm is -X_i."""
        return -self.pitch_arms


def worksheet_layout(front_arm: float, middle_arm: float, inner_arm: float) -> ModuleLayout:
    """Lever arms exactly as the worksheet builds them.

    LPitch = [-a, -a, -b, -b, -c, -c] followed by its negatives; LYaw =
    [a, -a, b, -b, c, -c] followed by ``op(-i, -LYaw)``, i.e. the negated list
    read backwards (the transcription's ``seq(op(-i, map(x -> -x, LYaw)))``).
    """
    half = np.array([-front_arm, -front_arm, -middle_arm, -middle_arm, -inner_arm, -inner_arm])
    pitch = np.concatenate([half, -half])
    yaw_half = np.array([front_arm, -front_arm, middle_arm, -middle_arm, inner_arm, -inner_arm])
    yaw = np.concatenate([yaw_half, -yaw_half[::-1]])
    side = np.array([(-1.0) ** i for i in range(1, N_MODULES + 1)])
    return ModuleLayout(pitch, yaw, side)


@dataclass(frozen=True)
class CantedGeometry:
    """Physics-mode kinematics: each magnet's axis n_i and its in-plane perpendicular t_i.

    Magnets on side s pull up and inward, n = (0, -s sin b, cos b) in body axes
    (X forward, Y toward side +1, Z up). They sit at Z = -w cot b below the centre
    of mass, so all magnet axes meet at it: roll then leaves every gap unchanged
    and only the passive magnetic spring restores it.
    """

    axis_rows: np.ndarray  # (12, 5): x_i = axis_rows[i] @ q, displacement along the magnet axis toward the rail
    perpendicular_rows: np.ndarray  # (12, 5): lateral displacement of the magnet across its rail
    positions: np.ndarray  # (12, 3)
    axes: np.ndarray  # (12, 3)


def canted_geometry(layout: ModuleLayout, cant: float, half_width: float) -> CantedGeometry:
    """Project the body motion q = (z, y, phi, theta, psi) onto every magnet, by r_i + omega x r_i."""
    s = layout.side
    X = layout.station
    Y = s * half_width
    Z = np.full(N_MODULES, -half_width / np.tan(cant))
    positions = np.column_stack([X, Y, Z])
    axes = np.column_stack([np.zeros(N_MODULES), -s * np.sin(cant), np.full(N_MODULES, np.cos(cant))])
    perpendicular = np.column_stack([np.zeros(N_MODULES), np.full(N_MODULES, np.cos(cant)), s * np.sin(cant)])

    def rows(directions):
        out = np.zeros((N_MODULES, 5))
        for i in range(N_MODULES):
            r = positions[i]
            # Displacement of point r for unit heave, sway and small rotations about X, Y, Z.
            basis = [np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]),
                     np.cross([1.0, 0.0, 0.0], r), np.cross([0.0, 1.0, 0.0], r), np.cross([0.0, 0.0, 1.0], r)]
            out[i] = [directions[i] @ b for b in basis]
        return out

    return CantedGeometry(rows(axes), rows(perpendicular), positions, axes)


def roll_spring(magnet_force: float, gap: float, pole_offset: float) -> float:
    """Lateral stiffness [N/m] of one magnet's fringing field across its rail, at pole offset e.

    The lateral pull of an offset pole pair is modelled as F_lat = (2/pi) F0 atan(u / z0)
    at lateral misalignment u; at the built-in offset e its slope is
    (2/pi) F0 z0 / (z0^2 + e^2). This is the magnetic spring that restores roll.
    """
    return 2.0 / np.pi * magnet_force * gap / (gap**2 + pole_offset**2)
