"""Unit registry and quantity parsing: pint at the boundary, plain SI floats inside.

Two traps of pint are handled here once (see shared numerics notes):
``Hz -> rad/s`` does not multiply by 2*pi, because pint treats the radian as
dimensionless, and ``turn`` is already an angle (2*pi rad), so ampere-turns get
a unit of their own.
"""

from __future__ import annotations

import functools
import math
import re
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pint

#: pint's optional integrations, none of which this package uses: pint imports them when they are installed
#: (dask.base alone took 0.12 s of every command's start-up), so they are hidden while pint itself is imported.
_PINT_EXTRAS = ("dask", "babel", "uncertainties")


@functools.cache
def registry() -> pint.UnitRegistry:
    """The one unit registry, made on first use (importing pint and parsing its definitions takes 0.3-0.5 s).

    pint's parsed definitions are cached on disk (pint's own ``cache_folder``); if that cache cannot be read
    or written the registry is built from the definitions file instead, with the same units.
    """
    hidden = [name for name in _PINT_EXTRAS if name not in sys.modules]
    for name in hidden:
        sys.modules[name] = None  # an import of it raises ImportError, find_spec returns None
    try:
        import pint
    finally:
        for name in hidden:
            del sys.modules[name]
    try:
        ureg = pint.UnitRegistry(cache_folder=":auto:")
    except Exception:  # an unwritable or half-written cache: parse the definitions again
        ureg = pint.UnitRegistry()
    # Ampere-turns are magnetomotive force; numerically they are amperes through one turn.
    ureg.define("A_turn = ampere")
    ureg.define("kA_turn = 1000 * A_turn")
    return ureg


def __getattr__(name: str):
    """``ureg`` and ``Q_`` (the registry's Quantity) are made on first access, not at import."""
    if name == "ureg":
        return registry()
    if name == "Q_":
        return registry().Quantity
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class Dimension:
    """A physical dimension a problem key must carry, with its SI unit for output."""

    name: str
    si_unit: str
    pint_dimensionality: str

    def check(self, quantity: pint.Quantity) -> bool:
        return quantity.dimensionality == registry().parse_expression(self.pint_dimensionality).dimensionality


MASS = Dimension("mass", "kg", "kg")
LENGTH = Dimension("length", "m", "m")
TIME = Dimension("time", "s", "s")
FORCE = Dimension("force", "N", "N")
STIFFNESS = Dimension("force per length", "N/m", "N/m")
CURRENT_GAIN = Dimension("force per ampere-turn", "N/A", "N/A")
AMPERE_TURNS = Dimension("ampere-turns", "A", "A")
AMPERE_TURN_RATE = Dimension("ampere-turns per second", "A/s", "A/s")
ACCELERATION = Dimension("acceleration", "m/s^2", "m/s^2")
VELOCITY = Dimension("velocity", "m/s", "m/s")
ANGULAR_FREQUENCY = Dimension("frequency", "rad/s", "1/s")
ANGLE = Dimension("angle", "rad", "rad")
MAGNET_CONSTANT = Dimension("force*length^2/ampere-turn^2", "N*m^2/A^2", "N*m^2/A^2")
DIMENSIONLESS = Dimension("dimensionless", "1", "")
MOMENT_OF_INERTIA = Dimension("moment of inertia", "kg*m^2", "kg*m^2")
DAMPING = Dimension("force per velocity", "N*s/m", "N*s/m")
VOLTAGE = Dimension("voltage", "V", "V")
RESISTANCE = Dimension("resistance", "ohm", "ohm")
INDUCTANCE = Dimension("inductance", "H", "H")
CURRENT = Dimension("current", "A", "A")
FLUX_DENSITY = Dimension("magnetic flux density", "T", "T")
# Guideway roughness PSD A*Omega^-2 with Omega in rad/m: A has units m^2/(rad/m) * (rad/m)^2 = m.
PSD_ROUGHNESS = Dimension("length (roughness coefficient)", "m", "m")
SPATIAL_FREQUENCY = Dimension("spatial frequency", "rad/m", "1/m")


#: One number (TOML-like: sign, decimals, exponent, inf, nan) at the start, the unit expression after it.
_NUMBER = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:inf|nan)\b)(.*)$", re.IGNORECASE)


def split_quantity(text: str) -> tuple[float, str]:
    """(number, unit text) of ``"0.3 m"`` as written (the unit text unparsed); ValueError without a leading number."""
    match = _NUMBER.match(text)
    if match is None:
        raise ValueError(f"{text!r} does not start with a number")
    return float(match.group(1)), match.group(2).strip()


def parse_quantity(text) -> pint.Quantity:
    """Parse ``"4192.5 slug"`` (exactly one number and one unit expression) into a pint quantity.

    pint's own expression parser multiplies juxtaposed tokens, so ``"4192.5 slug 3"``
    would silently be three times the mass, and it evaluates sums and products of
    numbers. Here the number is read alone and the rest must be a unit expression
    with no number in it (pint refuses a scaling factor in a unit).

    Raises
    ------
    ValueError
        For anything but one number followed by one unit expression.
    """
    if not isinstance(text, str):
        return registry().Quantity(float(text))
    match = _NUMBER.match(text)
    if match is None:
        raise ValueError(f"{text!r} does not start with a number")
    number, unit = match.group(1), match.group(2).strip()
    ureg = registry()
    try:
        units = ureg.parse_units(unit) if unit else ureg.dimensionless
    except Exception as exc:  # pint raises several unrelated types for bad unit strings
        raise ValueError(f"{text!r} is not one number and one unit ({unit!r}: {exc.__class__.__name__})") from None
    return ureg.Quantity(float(number), units)


def frequency_convention(quantity: pint.Quantity) -> str | None:
    """``"cycles"`` for a value in Hz (kHz, ...), ``"angle"`` for an angle per time (rad/s, deg/s, rpm), else None.

    pint treats the radian as dimensionless, so ``1/s`` or ``1/min`` pass a
    frequency's dimension check and could mean cycles or radians per time:
    only these two spellings say which.
    """
    names = quantity.units._units
    if any(unit == "hertz" for name in names for _, unit, _ in registry().parse_unit_name(name)):
        return "cycles" if len(names) == 1 and next(iter(names.values())) == 1 else None
    radians = registry().get_root_units(quantity.units)[1]._units.get("radian", 0)
    return "angle" if radians == 1 else None


def to_si(quantity: pint.Quantity, dimension: Dimension) -> float:
    """Convert to the SI magnitude of ``dimension``; frequencies in Hz get their 2*pi.

    Raises
    ------
    ValueError
        For a frequency in a pure 1/time unit (see :func:`frequency_convention`).
    """
    if dimension is ANGULAR_FREQUENCY:
        convention = frequency_convention(quantity)
        if convention is None:
            raise ValueError(f"'{quantity:~}' is ambiguous (a pure 1/time unit could mean Hz or rad/s)")
        if convention == "cycles":
            return float(quantity.to("Hz").magnitude) * 2.0 * math.pi
    if dimension is DIMENSIONLESS:
        return float(quantity.to("dimensionless").magnitude)
    return float(quantity.to(dimension.si_unit).magnitude)


def from_si(value_si: float, dimension: Dimension, display_unit: str) -> float:
    """Express an SI magnitude in ``display_unit`` (Hz is handled as cycles per second)."""
    if dimension is ANGULAR_FREQUENCY and "hz" in display_unit.lower():
        return value_si / (2.0 * math.pi) / registry().Quantity(1, display_unit).to("Hz").magnitude
    return float(registry().Quantity(value_si, dimension.si_unit).to(display_unit).magnitude)
