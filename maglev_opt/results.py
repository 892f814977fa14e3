"""Typed results shared by every stage: the one NaN-to-None rule, SI units in field metadata, and ``Limit``.

A result is a frozen dataclass whose float fields declare their SI unit with
:func:`si`; :func:`units_of` reads the units map back from the class and
:func:`finite` makes any result tree JSON-safe (NaN and inf become null). A
:class:`Limit` decides whether it is satisfied in exactly one place,
:meth:`Limit.check`, from its value, bound and sense.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["RATE", "Limit", "LimitKey", "channel_row", "finite", "row_key", "si", "units_of"]

#: The SI unit of a real part of an eigenvalue (spectral abscissa, decay rate: x ~ exp(-alpha t)), everywhere.
#: Frequencies (imaginary parts, crossovers, bandwidths) are rad/s.
RATE = "1/s"


def si(unit: str, default: Any = dataclasses.MISSING, **kw) -> Any:
    """A dataclass field carrying its SI unit in the metadata (``"1"`` for a pure number)."""
    if default is dataclasses.MISSING:
        return field(metadata={"unit": unit}, **kw)
    return field(default=default, metadata={"unit": unit}, **kw)


def units_of(cls) -> dict[str, str]:
    """Field name -> SI unit of every field of ``cls`` declared with :func:`si`."""
    return {f.name: f.metadata["unit"] for f in dataclasses.fields(cls) if "unit" in f.metadata}


def finite(obj):
    """JSON has no NaN or inf: every non-finite float becomes None, numpy scalars plain Python numbers."""
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        obj = obj.item()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    return obj


SENSES = ("upper", "lower")

#: Label of each kind of limit: how a key is read by people (the JSON carries the key itself as well).
_KIND_LABELS = {
    "gap_error": "peak gap error", "coil_current": "peak coil current", "sc_ramp_rate": "peak superconductor ramp rate",
    "coil_current_unsaturated": "peak coil current (unsaturated law)",
    "Ms": "Ms", "phase_margin": "phase margin", "delay_margin": "delay margin", "gain_margin_upper": "upper gain margin",
    "gain_margin_lower": "lower gain margin", "damping": "closed-loop damping", "decay_rate": "decay rate",
    "stability": "closed-loop stability", "spectral_radius": "spectral_radius", "gain_range": "within tune.gain_range of the closed form",
    "smallest_gap": "smallest air gap",
}


@dataclass(frozen=True, order=True)
class LimitKey:
    """What a limit is, as data: its kind, and where it is read (scenario, controller channel, plant model, vehicle
    module or magnet, tuned variable, car model). Frozen and hashable: every map of limits is keyed by it, and its
    :attr:`label` is derived from it, never parsed back.

    ``model`` is None in a limit that is the worst over a model set (the model it was found at is ``Limit.model``).
    """

    kind: str
    scenario: str | None = None
    channel: str | None = None
    model: int | None = None
    module: int | None = None
    variable: str | None = None  # the tuned variable of a gain_range limit (Ka, Kv, Ki, Kf, omega_z)
    car: str | None = None  # the car model a car limit is read on (linear, nonlinear)

    def __post_init__(self):
        if self.kind not in _KIND_LABELS:
            raise ValueError(f"unknown limit kind {self.kind!r}; known: {', '.join(_KIND_LABELS)}")

    @property
    def label(self) -> str:
        """The limit's name as people read it: "peak coil current, step", "heave: Ms", "vehicle peak gap error,
        step_passing, module 3", "Ki within tune.gain_range of the closed form"."""
        text = _KIND_LABELS[self.kind]
        if self.kind == "gain_range":
            text = f"{self.variable} {text}"
        if self.scenario is not None:
            text = f"{text}, {self.scenario}"
        if self.module is not None:
            text = f"{text}, module {self.module}"
        if self.car is not None:
            text = f"car ({self.car}): {text}"
        elif self.module is not None:
            text = f"vehicle {text}"
        if self.channel is not None:
            text = f"{self.channel}: {text}"
        return text

    def replace(self, **changes) -> LimitKey:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}

    @classmethod
    def from_dict(cls, data: dict) -> LimitKey:
        return cls(**data)


@dataclass(frozen=True)
class Limit:
    """One limit evaluated for one design: ``value <= bound`` (sense "upper") or ``value >= bound`` ("lower").

    ``value``, ``bound`` and ``nlp_value`` are in ``unit`` (SI); ``model`` is the
    index of the plant model in the model set where the value was found (the
    worst one); ``margin_to_bound`` is how far inside its bound the value is,
    relative to the bound (negative: violated). Build it with :meth:`check`.
    """

    name: str
    value: float
    bound: float
    sense: str
    unit: str
    active: bool
    satisfied: bool
    nlp_value: float | None = None
    model: int = 0
    time: float | None = si("s", None)
    margin_to_bound: float | None = si("1", None)
    delay_model: str | None = None  # which model of the loop delay the value was computed with (None: no delay)
    value_tolerance: float = si("1", 0.0)  # the value is known to this relative tolerance; satisfied leaves it to spare
    key: LimitKey | None = None  # what the limit is (``name`` is its label)

    @classmethod
    def check(cls, key: LimitKey, value: float, bound: float, sense: str, unit: str, *, tolerance: float = 0.0,
              strict: bool = False, active: bool | None = None, nlp_value: float | None = None, model: int = 0,
              time: float | None = None, value_tolerance: float = 0.0) -> Limit:
        """The limit with ``satisfied`` decided here and nowhere else.

        Parameters
        ----------
        key : LimitKey
            What the limit is; its label is the limit's ``name``.
        tolerance : float
            Relative slack the caller's policy allows beyond the bound (0: none).
        strict : bool
            ``value < bound`` ("upper") or ``value > bound`` ("lower"): e.g. stability,
            spectral abscissa < 0, where equality is not enough.
        active : bool, optional
            Default: the value is within ``tolerance`` of the bound (relative).
        value_tolerance : float
            The value is known only to this relative tolerance (a peak refined until it moved by at most that):
            an upper bound is met only when ``value * (1 + value_tolerance) <= bound``, a lower one when
            ``value * (1 - value_tolerance) >= bound``. The opposite of ``tolerance``: it never loosens.
        """
        if sense not in SENSES:
            raise ValueError(f"sense must be one of {SENSES}, got {sense!r}")
        value, bound = float(value), float(bound)
        if math.isnan(value):
            satisfied = False  # a figure that could not be computed satisfies nothing
        elif sense == "upper":
            edge = bound * (1 + tolerance) if bound >= 0 else bound * (1 - tolerance)
            known = value + abs(value) * value_tolerance  # the largest the value may be
            satisfied = known < edge if strict else known <= edge
        else:
            edge = bound * (1 - tolerance) if bound >= 0 else bound * (1 + tolerance)
            known = value - abs(value) * value_tolerance
            satisfied = known > edge if strict else known >= edge
        if active is None:
            active = abs(value - bound) <= tolerance * abs(bound)
        margin = None
        if bound != 0 and math.isfinite(value) and math.isfinite(bound):
            margin = ((bound - value) if sense == "upper" else (value - bound)) / abs(bound)
        if not isinstance(key, LimitKey):
            raise TypeError(f"a limit is named by its LimitKey, not {type(key).__name__} {key!r}")
        return cls(key.label, value, bound, sense, unit, bool(active), bool(satisfied),
                   None if nlp_value is None else float(nlp_value), int(model), time, margin,
                   value_tolerance=float(value_tolerance), key=key)

    def with_key(self, key: LimitKey) -> Limit:
        """The same limit under another key (e.g. its channel added): its name follows."""
        return dataclasses.replace(self, key=key, name=key.label)

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["key"] = None if self.key is None else self.key.to_dict()
        return out


def row_key(row: dict) -> LimitKey:
    """The key of a limit given as its ``to_dict`` (a JSON row)."""
    return LimitKey.from_dict(row["key"])


def channel_row(row: dict, channel: str) -> dict:
    """A limit's ``to_dict`` row as one channel's (its key and so its name carry the channel)."""
    key = row_key(row).replace(channel=channel)
    return dict(row, key=key.to_dict(), name=key.label)
