"""The nonlinear lifting magnet f = K I^2 / z^2, its operating point and its CasADi linearization."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from functools import cache

import casadi as ca

from ..problem import PlantSpec

#: Rail contact: a magnet whose air gap falls to this fraction of its nominal gap is on the rail. At 1 % of z0,
#: K I^2 / z^2 is already 10^4 times the preload and nothing pulls the magnet back, yet a solver still resolves the approach.
CONTACT = 0.01


def magnet_force(magnet_constant, ampere_turns, gap):
    """The lifting magnet's pull toward the rail, f = K I^2 / z^2 [N]: the one force law of the package.

    Plain arithmetic, so it takes floats, numpy arrays (elementwise) and CasADi expressions alike.
    """
    return magnet_constant * ampere_turns**2 / gap**2


def force_above_preload(preload, current_ratio, gap_ratio):
    """f - F0 of a magnet held at its equilibrium by F0 = K I0^2 / z0^2, from r = (I / I0)(z0 / z): F0 (r^2 - 1).

    :func:`magnet_force` with K = F0 z0^2 / I0^2, written as (r - 1)(r + 1) so that a small deviation loses no
    digits to the cancellation of f and F0 (floats, numpy arrays and CasADi expressions alike).
    """
    r = current_ratio * gap_ratio
    return preload * (r - 1) * (r + 1)


def force_gap(gap, nominal_gap, maximum=None):
    """The gap the force law is evaluated at: ``gap``, floored at half the contact gap (0.5 CONTACT z0).

    A solver's trial step may overshoot the rail; below the floor the force stays finite, so that the contact event
    (at CONTACT z0, above the floor) can still be located. ``maximum`` is the elementwise max of the caller's algebra
    (``numpy.maximum``, ``casadi.fmax``; the builtin ``max`` for floats, the default).
    """
    return (maximum or max)(gap, 0.5 * CONTACT * nominal_gap)


@cache
def magnet_force_function() -> ca.Function:
    """CasADi Function ``force(gap, ampere_turns, magnet_constant)`` = K I^2 / z^2 (toward the rail)."""
    z = ca.SX.sym("gap")
    i = ca.SX.sym("ampere_turns")
    k = ca.SX.sym("magnet_constant")
    return ca.Function("magnet_force", [z, i, k], [magnet_force(k, i, z)], ["gap", "ampere_turns", "magnet_constant"], ["force"])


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

    With ``stiffness`` and ``current_gain`` given, a nominal gap (if any) fixes the nonlinear magnet consistent with
    them (:meth:`PlantSpec.magnet_at_rest`). From first principles (worksheet.md section 6), the magnet carries
    F0 = m g / cos(cant) and Kz, KIc come from CasADi's Jacobian of f at (z0, I0).
    """
    rest = plant.magnet_at_rest()
    if plant.stiffness is not None:
        if rest is None:
            return OperatingPoint(plant.mass, plant.stiffness, plant.current_gain, "given")
        force, gap, ampere_turns, constant = rest
        return OperatingPoint(plant.mass, plant.stiffness, plant.current_gain, "given", gap, ampere_turns, constant, force)
    force, gap, ampere_turns, constant = rest
    stiffness, current_gain = (float(v) for v in magnet_linearization_function()(gap, ampere_turns, constant))
    return OperatingPoint(plant.mass, stiffness, current_gain, "first principles", gap, ampere_turns, constant, force)
