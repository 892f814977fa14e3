"""Problem files: TOML with units, validated once into frozen dataclasses (all SI inside).

This module is the single boundary between user input and numerics. Every
malformed input is turned into a :class:`~maglev_opt.errors.ProblemError` that
names the file, the key and the fix; nothing downstream validates again.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import hashlib
import math
import re
import sys
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import units as U
from .errors import ProblemError

REQUIRED = object()


@dataclass(frozen=True)
class KeySpec:
    """How one problem key is parsed: its dimension (or Python type), default and checks."""

    kind: Any  # a units.Dimension, or one of float, int, str, bool
    default: Any = REQUIRED
    positive: bool = False
    nonnegative: bool = False
    choices: tuple = ()
    example: str = ""
    doc: str = ""
    minimum: float | None = None
    maximum: float | None = None


@dataclass(frozen=True)
class Records:
    """The kind of a key that holds an array of tables (``[[vehicle.magnets]]``), each parsed as the section ``cls``."""

    cls: type
    minimum: int = 0

    @property
    def __name__(self) -> str:  # noqa: D401 - the reference table's "unit" column
        return "array of tables"


def key(kind, default=REQUIRED, **kw) -> Any:
    """Declare a dataclass field as a problem key (the spec rides in the field metadata)."""
    spec = KeySpec(kind, default, **kw)
    return field(default=None if default is REQUIRED else default, metadata={"spec": spec})


@dataclass(frozen=True)
class Range:
    """The physically sensible values of a quantity (SI, inclusive), and the argument for them."""

    low: float
    high: float
    why: str


_KM = "a kilometre: beyond any vehicle dimension, guideway drop or irregularity"
#: Every dimensioned key is checked against its own entry in KEY_RANGES, else its dimension's entry here, at
#: parse time: a finite but absurd value (1e308 kg) is bad input, not a crash three stages later.
DIMENSION_RANGES: dict = {
    U.MASS: Range(0.0, 1e6, "1000 t: beyond any maglev car (the worksheet's is 61 t)"),
    U.LENGTH: Range(-1e3, 1e3, _KM),
    U.TIME: Range(0.0, 3600.0, "an hour: longer than any levitation transient or simulated scenario"),
    U.FORCE: Range(-1e8, 1e8, "1e8 N: beyond the weight of any train (the worksheet's gust is 44 kN)"),
    U.STIFFNESS: Range(0.0, 1e10, "1e10 N/m: 200 times the worksheet's magnet (4.9e7 N/m)"),
    U.CURRENT_GAIN: Range(0.0, 1e5, "1e5 N per ampere-turn: 1000 times the worksheet's 80 N/A"),
    U.AMPERE_TURNS: Range(0.0, 1e7, "10 MA-turns: 200 times the worksheet's superconducting magnet (50 kA-turns)"),
    U.ACCELERATION: Range(0.0, 1000.0, "100 g"),
    U.VELOCITY: Range(0.0, 1000.0, "1000 m/s (3600 km/h): beyond any ground vehicle"),
    U.ANGULAR_FREQUENCY: Range(0.0, 1e6, "1e6 rad/s (160 kHz): beyond any coil, sensor or loop bandwidth"),
    U.ANGLE: Range(0.0, 2 * math.pi, "one turn"),
    U.MAGNET_CONSTANT: Range(0.0, 1.0, "1 N*m^2/A^2: 1.7e6 times the worksheet's magnet (6e-7)"),
    U.DIMENSIONLESS: Range(-1e6, 1e6, "a factor of a million"),
    U.MOMENT_OF_INERTIA: Range(0.0, 1e10, "1e10 kg*m^2: 8000 times the worksheet's car in pitch"),
    U.DAMPING: Range(0.0, 1e9, "1e9 N*s/m: a damper that stiff is a rigid link"),
    U.PSD_ROUGHNESS: Range(0.0, 1e-2, "1e-2 m: 1e6 times a good guideway (1e-8 m)"),
    U.SPATIAL_FREQUENCY: Range(0.0, 1e3, "1e3 rad/m: wavelengths below 6 mm, shorter than the magnet averages out"),
    U.VOLTAGE: Range(0.0, 1e5, "100 kV: beyond any chopper's DC link (EMS choppers run at a few hundred volts)"),
    U.RESISTANCE: Range(0.0, 1e3, "1 kohm: a coil that resistive dissipates its whole supply at a few amperes"),
    U.INDUCTANCE: Range(0.0, 1e3, "1 kH: 1000 times a large EMS magnet's coil (about 1 H)"),
    U.CURRENT: Range(0.0, 1e5, "100 kA: beyond any normal-conducting magnet's coil current"),
    U.FLUX_DENSITY: Range(0.0, 10.0, "10 T: beyond any iron's saturation (about 1.5-2.2 T)"),
}
KEY_RANGES: dict[str, Range] = {
    "plant.mass": Range(1.0, 1e6, "1 kg (a bench rig) to 1000 t (beyond any maglev car)"),
    "plant.nominal_gap": Range(1e-4, 0.5, "0.1 mm to 0.5 m: EMS gaps are 8-50 mm (the worksheet's is 2 in)"),
    "plant.gravity": Range(0.1, 100.0, "0.1 to 100 m/s^2: any place a guideway could stand"),
    "loop.delay": Range(0.0, 1.0, "a second: no levitation loop survives it (the worksheet's is 1 ms)"),
    "loop.coil_time_constant": Range(0.0, 10.0, "10 s: a coil that slow cannot levitate anything (the worksheet's is 2 ms)"),
    "spec.bandwidth": Range(2 * math.pi * 0.01, 2 * math.pi * 1e4, "0.01 Hz to 10 kHz: a loop slower cannot carry a car, "
                            "a faster one outruns every coil"),
    "scenarios.gust.horizon": Range(1e-3, 3600.0, "1 ms to an hour"),
    "scenarios.descent.horizon": Range(1e-3, 3600.0, "1 ms to an hour"),
    "scenarios.descent.duration": Range(1e-3, 3600.0, "1 ms to an hour"),
    "scenarios.step.horizon": Range(1e-3, 3600.0, "1 ms to an hour"),
    "uncertainty.mass_min": Range(0.1, 10.0, "a tenth to ten times the nominal mass"),
    "uncertainty.mass_max": Range(0.1, 10.0, "a tenth to ten times the nominal mass"),
    "ride.monte_carlo_step": Range(1e-6, 1.0, "1 us to 1 s (the cost cap bounds steps per run as well)"),
    "ride.monte_carlo_duration": Range(1e-2, 3600.0, "10 ms to an hour"),
    "vehicle.horizon": Range(1e-3, 3600.0, "1 ms to an hour"),
    "magnet.turns": Range(0.0, 1e5, "1e5 turns: beyond any EMS magnet's coil (a few hundred)"),
    "limits.superconductor_ramp_rate": Range(0.0, 1e9, "1e9 A/s (1e6 kA-turn/s): 400 times the worksheet's 2500 kA-turn/s, "
                                             "already beyond what a superconducting coil's supply voltage allows"),
}


def key_range(path: str, kind) -> Range | None:
    """The range a key's SI value must lie in: its own entry, else its dimension's (None for plain numbers)."""
    return KEY_RANGES.get(path) or DIMENSION_RANGES.get(kind)


# --------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class AssumedValue:
    """One ``[[problem.assumed]]`` entry: a key whose value has no published source, and why it is what it is."""

    # ``why`` first: the field ``key`` shadows the function key() in the class body once it is assigned.
    why: str = key(str, doc="what the value rests on instead of a source")
    # The range before ``key``, for the same reason as ``why``.
    low: str = key(str, "", example='"0 m"', doc="the low end of the range the value may lie in, written as the key's own value "
                                                "(default: half the value); the sensitivity study evaluates the car's decay rate and every limit of "
                                                "the pure check there")
    high: str = key(str, "", example='"0.6 m"', doc="the high end of that range (default: twice the value)")
    key: str = key(str, doc='the dotted key, as maglev-opt keys lists it ("loop.delay"; "vehicle.frames.mass" for every frame)')


@dataclass(frozen=True)
class ProblemInfo:
    name: str = key(str, "", doc="name of the study; results go to `results/<name>/` (default: file stem)")
    title: str = key(str, "", doc="one-line description shown in reports")
    assumed: tuple = key(Records(AssumedValue), (), doc="values without a published source: the report lists them with the "
                                                        "verdicts that rest on them")


@dataclass(frozen=True)
class DisplayUnits:
    length: str = key(str, "mm", doc="unit for gaps and gap errors in human output")
    force: str = key(str, "N", doc="unit for forces in human output")
    ampere_turns: str = key(str, "kA_turn", doc="unit for coil ampere-turns in human output")
    mass: str = key(str, "kg", doc="unit for masses in human output")
    gain_length: str = key(str, "m", doc="length unit for stiffness and Kf in human output (the worksheet: ft)")


@dataclass(frozen=True)
class ModelOptions:
    mode: str = key(
        str, "physics", choices=("physics", "worksheet"),
        doc="'worksheet' reproduces the worksheet's printed numbers, slips included; "
        "'physics' corrects slips 1, 2, 4 and 6",
    )


@dataclass(frozen=True)
class PlantSpec:
    mass: float = key(U.MASS, positive=True, example='"4192.5 slug"', doc="mass carried by the magnet loop")
    stiffness: float | None = key(
        U.STIFFNESS, None, positive=True, example='"3372000 lbf/ft"',
        doc="magnet stiffness Kz = df/dgap; omit to derive it from first principles",
    )
    current_gain: float | None = key(
        U.CURRENT_GAIN, None, positive=True, example='"17984 lbf/kA_turn"',
        doc="current gain KIc = df/dI; omit to derive it from first principles",
    )
    nominal_gap: float | None = key(U.LENGTH, None, positive=True, example='"2 in"', doc="nominal air gap z0")
    nominal_ampere_turns: float | None = key(
        U.AMPERE_TURNS, None, positive=True, example='"50 kA_turn"',
        doc="nominal ampere-turns I0 (first principles; give this or magnet_constant)",
    )
    magnet_constant: float | None = key(
        U.MAGNET_CONSTANT, None, positive=True, example='"3.5e-7 N*m^2/A^2"',
        doc="K in f = K I^2 / z^2 (first principles; give this or nominal_ampere_turns)",
    )
    cant_angle: float = key(
        U.ANGLE, 0.0, nonnegative=True, maximum=math.radians(89.0), example='"35 deg"',
        doc="magnet cant from vertical; the magnet carries m g / cos(cant) along its axis",
    )
    gravity: float = key(U.ACCELERATION, 9.80665, positive=True, example='"32.2 ft/s^2"', doc="gravitational acceleration")

    def magnet_at_rest(self) -> tuple[float, float, float, float] | None:
        """(force F0, gap z0, ampere-turns I0, constant K) of the nonlinear magnet f = K I^2 / z^2 behind the plant, or None
        without a nominal gap: the one arithmetic of the operating point (model.magnet.operating_point linearizes it).

        With Kz and KIc given, the magnet consistent with them: F0 = Kz z0 / 2, I0 = 2 F0 / KIc. From first principles
        (worksheet.md section 6) the magnet carries F0 = m g / cos(cant) and I0 or K is given.
        """
        gap = self.nominal_gap
        if gap is None:
            return None
        if self.stiffness is not None:
            force = self.stiffness * gap / 2.0
            ampere_turns = 2.0 * force / self.current_gain
            return force, gap, ampere_turns, force * gap**2 / ampere_turns**2
        force = self.mass * self.gravity / math.cos(self.cant_angle)
        if self.nominal_ampere_turns is not None:
            return force, gap, self.nominal_ampere_turns, force * gap**2 / self.nominal_ampere_turns**2
        return force, gap, gap * math.sqrt(force / self.magnet_constant), self.magnet_constant


@dataclass(frozen=True)
class LoopDynamics:
    coil_time_constant: float = key(
        U.TIME, 0.0, nonnegative=True, example='"5 ms"', doc="control-coil lag tau = Lc/Rc; 0 = ideal coil"
    )
    sensor_bandwidth: float = key(
        U.ANGULAR_FREQUENCY, 0.0, nonnegative=True, example='"200 Hz"',
        doc="first-order low-pass on the sensors; 0 = ideal sensors",
    )
    delay: float = key(U.TIME, 0.0, nonnegative=True, example='"1 ms"', doc="loop delay (Pade approximation); 0 = none")
    pade_order: int = key(int, 2, minimum=1, maximum=6, doc="order of the Pade approximation of the delay")


@dataclass(frozen=True)
class DesignSpec:
    damping: float = key(U.DIMENSIONLESS, positive=True, maximum=10.0, example="0.7071", doc="closed-loop damping ratio zeta")
    bandwidth: float = key(U.ANGULAR_FREQUENCY, positive=True, example='"10 Hz"', doc="closed-loop bandwidth wCL")


@dataclass(frozen=True)
class GustScenario:
    force: float = key(U.FORCE, 44482.216152605, example='"10000 lbf"', doc="step disturbance force Fd")
    horizon: float = key(U.TIME, 1.0, positive=True, example='"1 s"', doc="simulated time")


@dataclass(frozen=True)
class DescentScenario:
    drop: float = key(U.LENGTH, 0.3048, example='"1 ft"', doc="how far the guideway descends")
    duration: float = key(U.TIME, 10.0, positive=True, example='"10 s"', doc="time over which it descends (a ramp)")
    horizon: float = key(U.TIME, 10.0, positive=True, example='"10 s"', doc="simulated time")


@dataclass(frozen=True)
class StepScenario:
    height: float = key(U.LENGTH, 0.00635, example='"0.25 in"', doc="guideway step irregularity height")
    horizon: float = key(U.TIME, 1.0, positive=True, example='"1 s"', doc="simulated time")


@dataclass(frozen=True)
class Limits:
    coil_ampere_turns: float = key(
        U.AMPERE_TURNS, 15000.0, positive=True, example='"15 kA_turn"', doc="control-coil ampere-turn limit"
    )
    superconductor_ramp_rate: float = key(
        U.AMPERE_TURN_RATE, 0.0, nonnegative=True, example='"2000 kA_turn/s"',
        doc="largest rate of change of the superconducting coil's ampere-turns, in every scenario (AC loss and quench; 0 = none)",
    )


#: Section path -> dataclass. Order is the order of human-readable output.
SECTIONS: dict[str, type] = {
    "problem": ProblemInfo,
    "display": DisplayUnits,
    "model": ModelOptions,
    "plant": PlantSpec,
    "loop": LoopDynamics,
    "spec": DesignSpec,
    "scenarios.gust": GustScenario,
    "scenarios.descent": DescentScenario,
    "scenarios.step": StepScenario,
    "limits": Limits,
}
#: Sections that must appear in every problem file (the others have all-default keys).
REQUIRED_SECTIONS = ("plant", "spec")


def _feature_modules() -> list:
    """The public modules of ``maglev_opt.schema``: each exports ``SECTIONS`` and, optionally, ``CHECKS`` (a private
    module, ``_layout``, is what a check builds on, and loads its numerics only when a problem is parsed).

    Each feature (tuning, certificates, vehicle, sweeps) declares its own keys
    and cross-checks next to its code's concerns, and this one parser runs them all.
    """
    import importlib
    import pkgutil

    from . import schema

    return [importlib.import_module(f"{schema.__name__}.{info.name}")
            for info in sorted(pkgutil.iter_modules(schema.__path__), key=lambda i: i.name) if info.name[0] != "_"]  # public ones


#: Cross-checks of the feature sections, ``check(problem)`` raising ProblemError; run by parse_document.
CHECKS: list = []
_features_loaded = False


def _load_features() -> None:
    """Add the feature sections and checks once, on first use.

    Loaded lazily, not at import: the schema modules import this module's ``key``
    and sections, so importing them here at module level would run them against a
    half-initialised module.
    """
    global _features_loaded
    if _features_loaded:
        return
    _features_loaded = True
    for module in _feature_modules():
        SECTIONS.update(getattr(module, "SECTIONS", {}))
        CHECKS.extend(getattr(module, "CHECKS", ()))


@dataclass(frozen=True)
class Scenarios:
    gust: GustScenario
    descent: DescentScenario
    step: StepScenario


class FeatureSection:
    """A typed feature section of :class:`Problem` by path; ``optional``: None when the file has no such table."""

    def __init__(self, path: str, *, optional: bool = False):
        self.path, self.optional = path, optional

    def __get__(self, problem, owner=None):
        if problem is None:
            return self
        if self.optional and not problem.has(self.path):
            return None
        return problem.sections[self.path]


@dataclass(frozen=True)
class Problem:
    """A validated problem: every quantity a plain SI float."""

    source: str
    info: ProblemInfo
    display: DisplayUnits
    model: ModelOptions
    plant: PlantSpec
    loop: LoopDynamics
    spec: DesignSpec
    scenarios: Scenarios
    limits: Limits
    document: dict = field(repr=False, compare=False)  # the TOML tree after --set, for writing back; stages never read it
    sections: dict = field(default_factory=dict, repr=False)  # every parsed section by path, feature ones included
    given: frozenset = field(default=frozenset(), repr=False)  # the section paths the file (or --set) wrote
    given_keys: frozenset = field(default=frozenset(), repr=False)  # the keys ("section.key") the file (or --set) wrote

    def section(self, path: str):
        """A parsed section by its path, e.g. ``problem.section("tune")``."""
        return self.sections[path]

    def has(self, path: str) -> bool:
        """Whether the problem file gave the table ``path`` (a section with all defaults may be absent)."""
        return path in self.given

    def gives(self, key: str) -> bool:
        """Whether the problem file (or --set) wrote the key ``key`` ("section.key"), rather than leaving its default."""
        return key in self.given_keys

    # Typed feature sections (declared in maglev_opt.schema); stages use these, never the TOML tree.
    tune = FeatureSection("tune")  # schema.tune.TuneSpec
    constraints = FeatureSection("constraints")  # schema.tune.Constraints
    uncertainty = FeatureSection("uncertainty")  # schema.tune.Uncertainty (every interval holds 1: checked at parse time)
    sweep = FeatureSection("sweep", optional=True)  # schema.sweep.SweepSpec, None without a [sweep] table
    vehicle = FeatureSection("vehicle")  # schema.vehicle.VehicleSpec
    ride = FeatureSection("ride")  # schema.vehicle.RideSpec

    @property
    def name(self) -> str:
        return self.info.name

    @property
    def mode(self) -> str:
        return self.model.mode

    def replace(self, **sections) -> Problem:
        return dataclasses.replace(self, **sections)

    def with_(self, values: Mapping[str, Any] | None = None, **keys: Any) -> Problem:
        """A new problem with some keys changed, validated exactly as a problem file with those values would be.

        Parameters
        ----------
        values : mapping of str to value, optional
            Dotted keys, as in the problem file and ``maglev-opt keys`` (``"controller.structure"``,
            ``"scenarios.gust.force"``), to their new values.
        **keys
            The same with ``__`` for each dot: ``controller__structure="decentralized"``, ``tune__starts=1``.
            Applied after ``values``.

            A value is what the file would hold: a string with its unit for a quantity (``"4 kHz"``,
            ``"3000 slug"``, ``"2 ms"``), a plain number for a dimensionless key or a count, ``True``/``False``,
            a string for a choice; ``None`` removes the key, so that its default applies again.

        Returns
        -------
        Problem
            A new problem, with its own TOML (:meth:`to_toml`) and therefore its own :meth:`digest`. Its source
            (the file it was read from, which names it and its error messages) is this problem's.

        Raises
        ------
        ProblemError
            For an unknown or malformed key, a value of the wrong kind, dimension or range, or a failed cross-check:
            the same one-line message (file, key, fix) as the file with that value would give.
        """
        return parse_document(self.source, set_keys(self.source, self.document, dotted_keys(values, keys)))

    def digest(self) -> str:
        """Hash of the effective problem (file plus overrides), used to guard --resume."""
        import tomli_w

        return hashlib.sha256(tomli_w.dumps(self.document).encode()).hexdigest()

    def to_toml(self) -> str:
        import tomli_w

        return tomli_w.dumps(self.document)


# --------------------------------------------------------------------------- parsing


def _parse_value(source: str, path: str, raw: Any, spec: KeySpec) -> Any:
    kind = spec.kind
    if isinstance(kind, U.Dimension):
        return _parse_dimensioned(source, path, raw, spec)
    if isinstance(kind, Records):
        if not isinstance(raw, list) or not all(isinstance(item, dict) for item in raw):
            raise ProblemError(source, path, "must be an array of tables", f"write each entry as a [[{path}]] table")
        if len(raw) < kind.minimum:
            raise ProblemError(source, path, f"needs at least {kind.minimum} entries, got {len(raw)}", f"add [[{path}]] tables")
        return tuple(_parse_section(source, f"{path}[{i}]", kind.cls, item) for i, item in enumerate(raw))
    if kind is bool:
        if not isinstance(raw, bool):
            raise ProblemError(source, path, f"expected true or false, got {raw!r}", f"write {path.split('.')[-1]} = true")
        return raw
    if kind is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ProblemError(source, path, f"expected a whole number, got {raw!r}", f"write e.g. {path.split('.')[-1]} = {spec.default}")
        value = raw
    elif kind is float:
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise ProblemError(source, path, f"expected a number, got {raw!r}", "write a plain number")
        value = float(raw)
    elif kind is str:
        if not isinstance(raw, str):
            raise ProblemError(source, path, f"expected a string, got {raw!r}", 'write it in double quotes')
        if spec.choices and raw not in spec.choices:
            raise ProblemError(source, path, f"{raw!r} is not one of {', '.join(map(repr, spec.choices))}", f"use one of {', '.join(spec.choices)}")
        return raw
    else:  # pragma: no cover - schema programming error
        raise TypeError(f"unknown key kind {kind!r}")
    _check_range(source, path, value, spec, str(raw))
    return value


def _parse_dimensioned(source: str, path: str, raw: Any, spec: KeySpec) -> float:
    dim: U.Dimension = spec.kind
    example = spec.example or f'"1 {dim.si_unit}"'
    if isinstance(raw, bool) or not isinstance(raw, (str, int, float)):
        raise ProblemError(source, path, f"expected a quantity like {example}, got {raw!r}", f"write {path.split('.')[-1]} = {example}")
    if not isinstance(raw, str) and dim is not U.DIMENSIONLESS:
        raise ProblemError(source, path, f"the number {raw!r} has no unit", f"write it with a unit, e.g. {path.split('.')[-1]} = {example}")
    try:
        quantity = U.parse_quantity(raw)
    except ValueError as exc:
        raise ProblemError(source, path, str(exc), f"write it like {example}") from None
    if not isinstance(quantity.magnitude, (int, float)) or isinstance(quantity.magnitude, bool):
        raise ProblemError(source, path, f"{raw!r} is not a single number with a unit", f"write it like {example}")
    if not dim.check(quantity):
        raise ProblemError(
            source, path,
            f"{raw!r} has dimension {quantity.dimensionality} but {dim.name} is needed",
            f"give it in a unit of {dim.name}, e.g. {example}",
        )
    try:
        value = U.to_si(quantity, dim)
    except ValueError:  # a frequency in 1/s, 1/min, ...: cycles or radians?
        raise ProblemError(source, path, f"{raw!r} is ambiguous (a pure 1/time unit could mean Hz or rad/s)",
                           'write it in Hz or as an angle per time, e.g. "10 Hz" or "62.8 rad/s"') from None
    _check_range(source, path, value, spec, raw)
    return value


def _check_range(source: str, path: str, value: float, spec: KeySpec, shown: str) -> None:
    name = path.split(".")[-1]
    if not math.isfinite(value):
        raise ProblemError(source, path, f"{shown!r} is not finite", "give a finite value")
    if spec.positive and value <= 0:
        raise ProblemError(source, path, f"must be positive, got {shown!r}", f"give a positive value, e.g. {name} = {spec.example or 1}")
    if spec.nonnegative and value < 0:
        raise ProblemError(source, path, f"must not be negative, got {shown!r}", f"give zero or a positive value, e.g. {name} = {spec.example or 0}")
    if spec.minimum is not None and value < spec.minimum:
        raise ProblemError(source, path, f"must be at least {spec.minimum:g}, got {shown!r}", f"give a value >= {spec.minimum:g}")
    if spec.maximum is not None and value > spec.maximum:
        raise ProblemError(source, path, f"must be at most {spec.maximum:g} (in SI), got {shown!r}", f"give a value <= {spec.maximum:g}")
    bounds = key_range(path, spec.kind)
    if bounds is not None and not bounds.low <= value <= bounds.high:
        unit = spec.kind.si_unit
        raise ProblemError(source, path, f"{shown!r} is outside the physical range {bounds.low:g} to {bounds.high:g} {unit} ({bounds.why})",
                           f"give a value in that range, e.g. {name} = {spec.example or bounds.high}")


def _parse_section(source: str, path: str, cls: type, table: dict) -> Any:
    if not isinstance(table, dict):
        raise ProblemError(source, path, "must be a table", f"write it as a [{path}] table")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    retired = getattr(sys.modules.get(cls.__module__), "RETIRED", {}) if path == "tune" else {}
    for name in table:
        if name in retired:
            raise ProblemError(source, f"{path}.{name}", retired[name], "remove it")
        if name not in fields:
            hint = difflib.get_close_matches(name, fields, n=1)
            fix = f"did you mean {path}.{hint[0]}?" if hint else f"remove it; {path} takes {', '.join(fields)}"
            raise ProblemError(source, f"{path}.{name}", "unknown key", fix)
    values = {}
    for name, f in fields.items():
        spec: KeySpec = f.metadata["spec"]
        full = f"{path}.{name}"
        if name in table:
            values[name] = _parse_value(source, full, table[name], spec)
        elif spec.default is REQUIRED:
            raise ProblemError(source, full, "missing key", f"add {name} = {spec.example or '...'} under [{path}]")
        else:
            values[name] = spec.default
    return cls(**values)


def _lookup(document: dict, path: str) -> Any:
    node: Any = document
    for part in path.split("."):
        if not isinstance(node, dict):
            return None
        node = node.get(part)
        if node is None:
            return None
    return node


def _check_unknown_tables(source: str, document: dict) -> None:
    known_roots = {p.split(".")[0] for p in SECTIONS}
    nested = {p for p in SECTIONS if "." in p}
    for name, value in document.items():
        if name not in known_roots:
            hint = difflib.get_close_matches(name, sorted(known_roots), n=1)
            raise ProblemError(source, name, "unknown section", f"did you mean [{hint[0]}]?" if hint else f"remove it; sections are {', '.join(sorted(known_roots))}")
        if name not in SECTIONS:  # a pure container such as [scenarios]
            if not isinstance(value, dict):
                raise ProblemError(source, name, "must be a table", f"write it as [{name}.<name>] tables")
            children = {p.split(".", 1)[1] for p in nested if p.startswith(name + ".")}
            for child in value:
                if child not in children:
                    hint = difflib.get_close_matches(child, sorted(children), n=1)
                    raise ProblemError(source, f"{name}.{child}", "unknown section", f"did you mean [{name}.{hint[0]}]?" if hint else f"use one of {', '.join(sorted(children))}")


def apply_overrides(source: str, document: dict, overrides: list[str]) -> dict:
    """Apply ``--set KEY=VALUE`` overrides to the TOML tree (VALUE is a TOML value, or bare text)."""
    document = copy.deepcopy(document)
    for item in overrides:
        if "=" not in item:
            raise ProblemError(source, item, "--set needs KEY=VALUE", 'write e.g. --set plant.mass="3000 slug"')
        path, text = (s.strip() for s in item.split("=", 1))
        parts = path.split(".")
        if len(parts) < 2 or not all(parts):
            raise ProblemError(source, path, "--set needs a dotted key such as plant.mass", 'write e.g. --set plant.mass="3000 slug"')
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text  # bare text such as 3000 slug: take it as a string
        node = document
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ProblemError(source, path, f"{part} is a value, not a table", "override the value itself")
            node = child
        node[parts[-1]] = value
    return document


def dotted_keys(values: Mapping[str, Any] | None, keys: Mapping[str, Any]) -> dict[str, Any]:
    """One mapping of dotted keys from ``values`` (dotted already) and Python keywords (``__`` for each dot)."""
    if values is not None and not isinstance(values, Mapping):
        raise TypeError(f"overrides are a mapping of dotted keys to values, e.g. {{'plant.mass': '3000 slug'}}, not "
                        f"{type(values).__name__} (--set strings go to maglev_opt.problem.load_problem(path, [...]))")
    out = dict(values or {})
    out.update({name.replace("__", "."): value for name, value in keys.items()})
    return out


def set_keys(source: str, document: dict, values: Mapping[str, Any]) -> dict:
    """A copy of the TOML tree with each dotted key of ``values`` set to its value (``None``: the key removed).

    A value is a TOML scalar as Python holds it (str, int, float, bool; numpy scalars are taken as their Python
    value); the tree is validated afterwards by :func:`parse_document`, exactly as a file is.
    """
    document = copy.deepcopy(document)
    for path, value in values.items():
        example = 'e.g. plant.mass="3000 slug" (plant__mass="3000 slug" as a keyword)'
        parts = str(path).split(".")
        if not isinstance(path, str) or len(parts) < 2 or not all(parts):
            raise ProblemError(source, str(path), "needs a dotted key such as plant.mass", f"write {example}")
        if hasattr(value, "item") and not isinstance(value, (str, bytes)):  # numpy scalars: their Python value
            try:
                value = value.item()
            except (TypeError, ValueError):
                pass
        if value is not None and not isinstance(value, (str, bool, int, float)):
            raise ProblemError(source, path, f"{value!r} is not a value a problem file can hold",
                               'give a string with its unit ("4 kHz"), a number, true/false or a string choice')
        node = document
        for part in parts[:-1]:
            child = node.get(part) if value is None else node.setdefault(part, {})
            if child is None:  # removing a key of a table the file does not have: nothing to remove
                break
            if not isinstance(child, dict):
                raise ProblemError(source, path, f"{part} is a value, not a table", "set the value itself")
            node = child
        else:
            if value is None:
                node.pop(parts[-1], None)
            else:
                node[parts[-1]] = value
    return document


def _cross_checks(source: str, model: ModelOptions, plant: PlantSpec) -> None:
    given = [plant.stiffness is not None, plant.current_gain is not None]
    if any(given) and not all(given):
        missing = "plant.current_gain" if plant.stiffness is not None else "plant.stiffness"
        raise ProblemError(source, missing, "missing key (stiffness and current_gain go together)", f"add {missing} or remove its partner to derive both from first principles")
    direct = all(given)
    first_principles = [plant.nominal_ampere_turns is not None, plant.magnet_constant is not None]
    if direct and any(first_principles):
        extra = "plant.nominal_ampere_turns" if first_principles[0] else "plant.magnet_constant"
        raise ProblemError(source, extra, "over-determined plant: stiffness and current_gain are given", f"remove {extra}, or remove stiffness and current_gain to derive them")
    if not direct:
        if model.mode == "worksheet":
            raise ProblemError(source, "plant.stiffness", "worksheet mode needs the worksheet's Kz and KIc", 'add stiffness = "3372000 lbf/ft" and current_gain = "17984 lbf/kA_turn", or set model.mode = "physics"')
        if plant.nominal_gap is None:
            raise ProblemError(source, "plant.nominal_gap", "missing key (needed to derive Kz and KIc)", 'add nominal_gap = "2 in" under [plant]')
        if sum(first_principles) != 1:
            raise ProblemError(source, "plant.nominal_ampere_turns", "first principles need exactly one of nominal_ampere_turns and magnet_constant", 'give nominal_ampere_turns = "50 kA_turn" or magnet_constant, not both or neither')


def _check_assumed(source: str, info: ProblemInfo) -> None:
    """Every [[problem.assumed]] key must be a key of the schema (an array of tables' keys without their index), named
    once, and its range ends (``low``, ``high``) values of that key's kind."""
    known = {row["key"].replace("[]", ""): row for row in schema_reference()}
    seen: set[str] = set()
    for i, entry in enumerate(info.assumed):
        where = f"problem.assumed[{i}]"
        if entry.key not in known:
            hint = difflib.get_close_matches(entry.key, sorted(known), n=1)
            raise ProblemError(source, f"{where}.key", f"{entry.key!r} is no problem key",
                               f"did you mean {hint[0]!r}?" if hint else "name a key that maglev-opt keys lists")
        if entry.key in seen:
            raise ProblemError(source, f"{where}.key", f"{entry.key!r} is listed twice", "keep one entry per key")
        seen.add(entry.key)
        spec = key_spec(entry.key)
        for end in ("low", "high"):
            text = getattr(entry, end)
            if not text:
                continue
            # Each end parsed as the key itself is (its dimension, its range), so that moving the key there cannot fail.
            try:
                raw = text if isinstance(spec.kind, U.Dimension) else (int(text) if spec.kind is int else float(text))
                if not (isinstance(spec.kind, U.Dimension) or spec.kind in (int, float)):
                    raise ValueError("not a number")
                _parse_value(source, entry.key, raw, spec)
            except (ValueError, ProblemError) as exc:
                why = str(exc).split(": ", 2)[-1].split("; fix:")[0] if isinstance(exc, ProblemError) else "not a number"
                raise ProblemError(source, f"{where}.{end}", f"{text!r} is not a value of {entry.key} ({why})",
                                   f"write it as {entry.key} itself is written, e.g. {spec.example or 'a number'}") from None


#: A comment that calls its value assumed: the word, not "assumed target" of a value derived from an assumed target.
_ASSUMED_WORD = re.compile(r"\bassumed\b(?!\s+target)", re.IGNORECASE)
_TABLE = re.compile(r"^\s*\[\[?\s*([A-Za-z0-9_.]+)\s*\]\]?")
_ASSIGNMENT = re.compile(r"^\s*([A-Za-z0-9_]+)\s*=")


def _comment_of(line: str) -> str:
    """The comment of a TOML line: the text after the first # outside a string ("" without one)."""
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            return line[i + 1:]
    return ""


def commented_assumed(text: str) -> list[tuple[int, str]]:
    """(line, dotted key) of every value whose own comment calls it assumed (an array of tables' key without index)."""
    table, out = "", []
    for number, line in enumerate(text.splitlines(), start=1):
        header = _TABLE.match(line)
        if header:
            table = header.group(1)
            continue
        assignment = _ASSIGNMENT.match(line)
        if assignment and _ASSUMED_WORD.search(_comment_of(line)):
            out.append((number, f"{table}.{assignment.group(1)}" if table else assignment.group(1)))
    return out


def _check_assumed_comments(source: str, text: str, info: ProblemInfo) -> None:
    """A value whose comment says "assumed" must be listed in [[problem.assumed]]: the sensitivity study and the
    report rank only what the list names, so an assumption left out of it would carry verdicts unmeasured."""
    listed = {entry.key for entry in info.assumed}
    for number, dotted in commented_assumed(text):
        if dotted not in listed:
            raise ProblemError(source, dotted, f"line {number}'s comment calls the value assumed, but [[problem.assumed]] does not list it",
                               f'add [[problem.assumed]] key = "{dotted}" with its why, or say in the comment what the value rests on')


def parse_document(source: str, document: dict) -> Problem:
    """Validate a TOML tree (already read, overrides applied) into a :class:`Problem`."""
    _load_features()
    _check_unknown_tables(source, document)
    for path in REQUIRED_SECTIONS:
        if _lookup(document, path) is None:
            cls = SECTIONS[path]
            first = next(f for f in dataclasses.fields(cls) if f.metadata["spec"].default is REQUIRED)
            raise ProblemError(source, f"{path}.{first.name}", "missing key (no [" + path + "] table)", f"add a [{path}] table with {first.name} = {first.metadata['spec'].example}")
    parsed = {path: _parse_section(source, path, cls, _lookup(document, path) or {}) for path, cls in SECTIONS.items()}
    info: ProblemInfo = parsed["problem"]
    if not info.name:
        info = dataclasses.replace(info, name=Path(source).stem)
    _cross_checks(source, parsed["model"], parsed["plant"])
    _check_assumed(source, info)
    display_dims = {"length": U.LENGTH, "force": U.FORCE, "ampere_turns": U.AMPERE_TURNS, "mass": U.MASS, "gain_length": U.LENGTH}
    for name, dim in display_dims.items():
        path = f"display.{name}"
        unit = _lookup(document, path)
        if unit is not None:
            try:
                ok = dim.check(U.Q_(1, unit))
            except Exception:
                ok = False
            if not ok:
                raise ProblemError(source, path, f"{unit!r} is not a unit of {dim.name}", f"use e.g. {dim.si_unit}")
    problem = Problem(
        source=source,
        info=info,
        display=parsed["display"],
        model=parsed["model"],
        plant=parsed["plant"],
        loop=parsed["loop"],
        spec=parsed["spec"],
        scenarios=Scenarios(parsed["scenarios.gust"], parsed["scenarios.descent"], parsed["scenarios.step"]),
        limits=parsed["limits"],
        document=document,
        sections=parsed,
        given=frozenset(path for path in SECTIONS if isinstance(_lookup(document, path), dict)),
        given_keys=frozenset(f"{path}.{k}" for path in SECTIONS if isinstance(_lookup(document, path), dict)
                             for k, v in _lookup(document, path).items() if not isinstance(v, dict)),
    )
    # Every cross-check of the feature sections here, so bad input stops before the first stage of any job.
    for check in CHECKS:
        check(problem)
    return problem


def load_problem(path: str | Path, overrides: list[str] | tuple[str, ...] = (), *, values: Mapping[str, Any] | None = None) -> Problem:
    """Read, override and validate a problem file.

    Parameters
    ----------
    path : str or Path
        The TOML problem file.
    overrides : sequence of str, optional
        ``--set`` overrides, ``KEY=VALUE`` with a TOML value (``'plant.mass="3000 slug"'``).
    values : mapping of str to value, optional
        Dotted keys to Python values, applied after ``overrides`` (see :meth:`Problem.with_`).

    Raises
    ------
    ProblemError
        For an unreadable or unparsable file, unknown/missing keys, wrong
        dimensions or impossible values. The message names file, key and fix.
    """
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ProblemError(source, "", "no such problem file", "check the path (problems are in problems/*.toml)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProblemError(source, "", f"cannot read the file ({exc.__class__.__name__})", "give a readable UTF-8 TOML file") from None
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemError(source, "", f"not valid TOML ({exc})", "fix the TOML syntax there (strings in double quotes, one key = value per line)") from None
    document = apply_overrides(source, document, list(overrides))
    if values:
        document = set_keys(source, document, values)
    problem = parse_document(source, document)
    _check_assumed_comments(source, text, problem.info)
    return problem


def key_spec(dotted: str) -> KeySpec:
    """The :class:`KeySpec` of a dotted key ("plant.mass"; "vehicle.frames.mass" for a key of an array of tables)."""
    _load_features()
    section, _, name = dotted.rpartition(".")
    for path, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            spec: KeySpec = f.metadata["spec"]
            if f"{path}.{f.name}" == dotted:
                return spec
            if isinstance(spec.kind, Records) and f"{path}.{f.name}" == section:
                sub = {g.name: g.metadata["spec"] for g in dataclasses.fields(spec.kind.cls)}
                if name in sub:
                    return sub[name]
    raise KeyError(dotted)


def schema_reference() -> list[dict]:
    """Every key with its unit and default, for the README and ``maglev-opt keys``."""
    _load_features()
    rows = []
    for path, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            spec: KeySpec = f.metadata["spec"]
            kind = spec.kind
            unit = kind.si_unit if isinstance(kind, U.Dimension) else kind.__name__
            default = "required" if spec.default is REQUIRED else ("-" if spec.default is None else spec.default)
            rows.append({"key": f"{path}.{f.name}", "unit": unit, "default": default, "doc": spec.doc})
            if isinstance(kind, Records):
                for sub in dataclasses.fields(kind.cls):
                    s = sub.metadata["spec"]
                    rows.append({"key": f"{path}.{f.name}[].{sub.name}",
                                 "unit": s.kind.si_unit if isinstance(s.kind, U.Dimension) else s.kind.__name__,
                                 "default": "required" if s.default is REQUIRED else ("-" if s.default is None else s.default),
                                 "doc": s.doc})
    return rows
