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
from types import SimpleNamespace
from typing import Any

import numpy as np

__all__ = ["RATE", "Limit", "LimitKey", "LimitList", "channel_row", "display_scale", "finite", "limits_dataframe", "model_name",
           "row_key", "si", "units_of"]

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


def first_of_extreme(values, largest: bool = True, rel: float = 1e-7) -> int:
    """The first index whose value is within ``rel`` (relative) of the largest (or smallest) of ``values``: mirror-image
    modules tie to rounding (1e-16 to 3e-9: the passing step's lone steps are the exponential's action, whose
    rounding differs between two inputs), and a limit names the first of them on every run, not whichever rounding
    favours. 1e-7 lies a decade and a half above that rounding and below any difference a limit's printed digits show.
    A limit's value is still the extreme itself (the value at this index is within ``rel`` of it)."""
    v = np.asarray(values, dtype=float)
    best = float(v.max() if largest else v.min())
    near = v >= best - rel * abs(best) if largest else v <= best + rel * abs(best)
    return int(np.flatnonzero(near)[0])


SENSES = ("upper", "lower")

#: Label of each kind of limit: how a key is read by people (the JSON carries the key itself as well). A label is a
#: key of summary.json too (the tuning for sampling's nlp_bounds) and part of the report's paths, which "/" separates:
#: no "/" in a label (tests/test_results.py).
_KIND_LABELS = {
    "gap_error": "peak gap error", "coil_current": "peak coil current", "sc_ramp_rate": "peak superconductor ramp rate",
    "coil_current_unsaturated": "peak coil current (unsaturated law)",
    # A normal-conducting magnet's limits, each on the swing from the operating point (bound: the headroom left there).
    "current_swing": "peak current swing (0 <= I <= I_max)", "voltage": "peak chopper voltage swing (V_max - R I0)",
    "flux_density": "peak flux density swing (B_sat - B0)", "current_rate": "peak current rate (the chopper's at I_max and z_min)",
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
    # Where the value sits on a plateau (flat to 0.1 % from well before ``time``): the first time it is reached.
    plateau_from: float | None = si("s", None)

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


# --------------------------------------------------------------------------- limits as a table (notebooks)

#: The columns of :func:`limits_dataframe`, in order: the LimitKey's fields, then the limit's figures.
LIMIT_COLUMNS = ("name", "kind", "scenario", "channel", "model", "module", "variable", "car", "value", "bound", "sense",
                 "margin", "unit", "active", "satisfied", "time")


#: ``[display]``'s defaults, as :class:`maglev_opt.problem.DisplayUnits` declares them (this module is below
#: problem.py in the layers and cannot import it; tests/test_library_conventions.py keeps the two equal).
DEFAULT_DISPLAY = SimpleNamespace(length="mm", force="N", ampere_turns="kA_turn", mass="kg", gain_length="m")


def _display_units(display):
    """The display units of ``display``: a Problem, its DisplayUnits, or None (``[display]``'s defaults)."""
    if display is None:
        return DEFAULT_DISPLAY
    return getattr(display, "display", display)


def display_scale(unit: str, display=None) -> tuple[float, str]:
    """(factor, display unit) that turn a value in SI ``unit`` into the problem's display units.

    The text reports' choice (:data:`maglev_opt.display.DISPLAY_KIND`): lengths, forces, masses and ampere-turns
    in ``[display]``'s units, an angle in degrees, a time in ms; a unit without a display unit (``1``, ``1/s``,
    ``rad/s``, ``m/s^2``) is kept, with factor 1. Every conversion is linear: display value = factor * SI value.

    Parameters
    ----------
    unit : str
        The SI unit (a Limit's ``unit``, a Response's ``units[name]``).
    display : Problem or DisplayUnits, optional
        Whose display units (default: the defaults of ``[display]``).
    """
    from . import units as U
    from .display import display_kind

    d = _display_units(display)
    kind, _ = display_kind(unit)
    if kind == "length":
        return U.from_si(1.0, U.LENGTH, d.length), d.length
    if kind == "force":
        return U.from_si(1.0, U.FORCE, d.force), d.force
    if kind == "mass":
        return U.from_si(1.0, U.MASS, d.mass), d.mass
    if kind in ("ampere_turns", "ampere_turns/s"):
        return U.from_si(1.0, U.AMPERE_TURNS, d.ampere_turns), d.ampere_turns + ("/s" if kind == "ampere_turns/s" else "")
    if kind == "stiffness":
        shown = f"{d.force}/{d.gain_length}"
        return U.from_si(1.0, U.STIFFNESS, shown), shown
    if kind == "current_gain":
        shown = f"{d.force}/{d.ampere_turns}"
        return U.from_si(1.0, U.CURRENT_GAIN, shown), shown
    if kind == "kf":
        return (U.from_si(1.0, U.AMPERE_TURNS, d.ampere_turns) / U.from_si(1.0, U.LENGTH, d.gain_length),
                f"{d.ampere_turns}/{d.gain_length}")
    if kind == "deg":
        return math.degrees(1.0), "deg"
    if kind == "ms":
        return 1e3, "ms"
    return 1.0, unit


def model_name(model: dict) -> str:
    """A plant model of a model set (an entry of ``result.models``) as people read it: its ``name`` if it has one,
    else its vehicle mode (none for the module loop) and its factors on the nominal plant, e.g.
    ``"pitch: mass x0.55, Kz x1.1, KIc x0.9"``."""
    if model.get("name"):
        return str(model["name"])
    factors = ", ".join(f"{label} x{model[k]:.4g}" for k, label in
                        (("mass_factor", "mass"), ("stiffness_factor", "Kz"), ("current_gain_factor", "KIc")) if k in model)
    mode = model.get("mode")
    if mode and mode != "module loop":
        return f"{mode}: {factors}" if factors else str(mode)
    return factors or "model"


def limits_dataframe(limits, *, units: str = "display", display=None, models=None):
    """Limits as a pandas DataFrame, one row per limit: the LimitKey's fields and the limit's figures.

    Parameters
    ----------
    limits : iterable of Limit
        E.g. ``mo.tune(p).constraints`` or a LimitTable.
    units : {"display", "si"}
        ``"display"`` (default): value and bound in the problem's display units (:func:`display_scale`: the phase
        margin in deg, a delay margin in ms, gap errors in ``display.length``, ...) and ``model`` the plant
        model's name (:func:`model_name`, when ``models`` is given). ``"si"``: every figure as the Limit holds it
        (SI, the phase margin in rad) and ``model`` its index into ``models``.
    display : Problem or DisplayUnits, optional
        Whose display units (default: the defaults of ``[display]``).
    models : sequence of dict, optional
        The model set the limits' ``model`` indices point into (``result.models``).

    Returns
    -------
    pandas.DataFrame
        Columns ``name`` (the label), ``kind``, ``scenario``, ``channel``, ``model`` (where the value was found:
        the worst model), ``module``, ``variable``, ``car``, ``value``, ``bound``, ``sense``, ``margin`` (how far
        inside its bound, relative to the bound: negative when violated; the same in both unit systems),
        ``unit``, ``active``, ``satisfied``, ``time`` (s, of a peak). ``frame.attrs["units"]`` is ``units``.

    Raises
    ------
    ImportError
        When pandas is not installed (maglev-opt does not depend on it).
    ValueError
        For ``units`` other than "display" or "si".
    """
    if units not in ("display", "si"):
        raise ValueError(f"units must be 'display' or 'si', not {units!r}")
    try:
        import pandas as pd
    except ImportError:
        raise ImportError("to_dataframe needs pandas, which maglev-opt does not depend on; fix: pip install "
                          "maglev-opt[notebook] (or pip install pandas)") from None
    models = list(models) if models is not None else None
    rows = []
    for c in limits:
        key = c.key if c.key is not None else LimitKey("stability")  # every Limit made by Limit.check has its key
        index = key.model if key.model is not None else c.model
        value, bound, unit = c.value, c.bound, c.unit
        model: Any = index
        if units == "display":
            factor, unit = display_scale(c.unit, display)
            value, bound = value * factor, bound * factor
            if models is not None and 0 <= index < len(models):
                model = model_name(models[index])
        rows.append({"name": c.name, "kind": key.kind, "scenario": key.scenario, "channel": key.channel, "model": model,
                     "module": key.module, "variable": key.variable, "car": key.car, "value": value, "bound": bound,
                     "sense": c.sense, "margin": c.margin_to_bound, "unit": unit, "active": c.active,
                     "satisfied": c.satisfied, "time": c.time})
    frame = pd.DataFrame(rows, columns=list(LIMIT_COLUMNS))
    frame.attrs["units"] = units
    return frame


class LimitList(list):
    """A list of :class:`Limit` (exactly a list to every caller) that also knows the display units and the model set
    its limits were read at, for :meth:`to_dataframe`: what ``ControllerTuneResult.constraints`` returns."""

    def __init__(self, limits=(), *, display=None, models=None):
        super().__init__(limits)
        self.display = display
        self.models = None if models is None else list(models)

    def to_dataframe(self, units: str = "display"):
        """The limits as a pandas DataFrame (:func:`limits_dataframe`).

        Parameters
        ----------
        units : {"display", "si"}
            ``"display"`` (default): the problem's display units (phase margin in deg, ...), models by name;
            ``"si"``: the Limit's own SI figures, models by index.
        """
        return limits_dataframe(self, units=units, display=self.display, models=self.models)
