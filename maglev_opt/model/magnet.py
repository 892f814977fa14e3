"""The nonlinear lifting magnet f = K I^2 / z^2, its operating point and its CasADi linearization."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from functools import cache

import casadi as ca

from ..problem import PlantSpec


@cache
def magnet_force_function() -> ca.Function:
    """CasADi Function ``force(gap, ampere_turns, magnet_constant)`` = K I^2 / z^2 (toward the rail)."""
    z = ca.SX.sym("gap")
    i = ca.SX.sym("ampere_turns")
    k = ca.SX.sym("magnet_constant")
    return ca.Function("magnet_force", [z, i, k], [k * i**2 / z**2], ["gap", "ampere_turns", "magnet_constant"], ["force"])


@cache
def magnet_linearization_function() -> ca.Function:
    """CasADi Function giving (Kz, KIc) at (gap, ampere_turns, magnet_constant) by automatic differentiation.

    Kz is the derivative with respect to the magnet's displacement *toward* the
    rail, which closes the gap: Kz = -df/dz > 0 is the destabilising stiffness.
    """
    z = ca.SX.sym("gap")
    i = ca.SX.sym("ampere_turns")
    k = ca.SX.sym("magnet_constant")
    force = magnet_force_function()(z, i, k)
    stiffness = -ca.jacobian(force, z)
    current_gain = ca.jacobian(force, i)
    return ca.Function(
        "magnet_linearization", [z, i, k], [stiffness, current_gain],
        ["gap", "ampere_turns", "magnet_constant"], ["stiffness", "current_gain"],
    )


@dataclass(frozen=True)
class OperatingPoint:
    """The linear plant (m, Kz, KIc) and, where known, the nonlinear operating point behind it (SI)."""

    mass: float
    stiffness: float
    current_gain: float
    derivation: str  # "given" or "first principles"
    gap: float | None = None
    ampere_turns: float | None = None
    magnet_constant: float | None = None
    force: float | None = None

    @property
    def omega_ol(self) -> float:
        """Open-loop unstable pole sqrt(Kz/m) in rad/s."""
        return math.sqrt(self.stiffness / self.mass)

    @property
    def parameters(self) -> list[float]:
        """The closed loop's ``plant`` input: [m, Kz, KIc]."""
        return [self.mass, self.stiffness, self.current_gain]

    @property
    def has_nonlinear_model(self) -> bool:
        return self.magnet_constant is not None

    def to_dict(self) -> dict:
        return asdict(self)


def operating_point(plant: PlantSpec) -> OperatingPoint:
    """Resolve a validated plant table into the linear plant and its operating point.

    With ``stiffness`` and ``current_gain`` given, a nominal gap (if any) fixes the
    nonlinear magnet consistent with them: F0 = Kz z0 / 2, I0 = 2 F0 / KIc. From
    first principles (worksheet.md section 6), the magnet carries F0 = m g / cos(cant)
    and Kz, KIc come from CasADi's Jacobian of f at (z0, I0).
    """
    if plant.stiffness is not None:
        if plant.nominal_gap is None:
            return OperatingPoint(plant.mass, plant.stiffness, plant.current_gain, "given")
        force = plant.stiffness * plant.nominal_gap / 2.0
        ampere_turns = 2.0 * force / plant.current_gain
        constant = force * plant.nominal_gap**2 / ampere_turns**2
        return OperatingPoint(plant.mass, plant.stiffness, plant.current_gain, "given",
                              plant.nominal_gap, ampere_turns, constant, force)
    force = plant.mass * plant.gravity / math.cos(plant.cant_angle)
    gap = plant.nominal_gap
    if plant.nominal_ampere_turns is not None:
        ampere_turns = plant.nominal_ampere_turns
        constant = force * gap**2 / ampere_turns**2
    else:
        constant = plant.magnet_constant
        ampere_turns = gap * math.sqrt(force / constant)
    stiffness, current_gain = (float(v) for v in magnet_linearization_function()(gap, ampere_turns, constant))
    return OperatingPoint(plant.mass, stiffness, current_gain, "first principles", gap, ampere_turns, constant, force)
