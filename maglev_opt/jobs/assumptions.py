"""What rests on each assumed value, measured: every ``[[problem.assumed]]`` key moved, the chosen design held, and the
verdicts computed again.

For each assumed value the problem is rebuilt with it at the ends of its range (the entry's ``low`` and ``high``, else
half and twice the value) and at +-1 % about it, every other key as given; the chosen design's gains are held. At each
point the study computes

- the car's decay rate: -max Re(lambda) of the loop the vehicle stage certifies (the coupled car, or its quotient by
  the force-free integrators; the module loop in worksheet mode), by eigenvalues. At the problem's own values the
  certificate's rate and this one agree to the certificate's tolerance (it certifies a rate just below -max Re);
- every limit of every channel by the pure check (:func:`maglev_opt.analysis.check.check`, the tuner's and the tune
  stage's): whether it holds, and its relative margin to its bound (``Limit.margin_to_bound``; a bound of 0, such as
  stability, has a verdict and no margin). The active limits of the tuned design are reported one by one, with the
  worst margin over every limit (-inf where a limit without a margin fails);
- at the range's ends (physics mode), the car's gap and coil limits at every magnet, as the vehicle stage reads them
  on the problem's own delay model (:func:`~maglev_opt.jobs.vehicle.car_limits`; the stage then refines the passing
  step to the exact delay): the worst margin, and their verdicts among the flips.

The derivative is the central difference over +-1 %, per unit of the key's SI value (for a key of one value) and as
the change per relative change, d metric / d ln x (every entry of an array of tables scaled together). An entry's
influence is the largest change over its range of any of these figures, relative for the decay rate (over its value at
the problem's) and absolute for a margin (already relative); infinite where a limit's verdict flips or the car turns
unstable. The report ranks the assumptions by it. Not measured here (each needs a nonlinear car or an export study per
point): the nonlinear car, ride quality and the export; an entry whose key moves none of the measured figures says so.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import MaglevError
from ..problem import Problem, key_spec, parse_document
from ..results import RATE, LimitKey
from ..units import Dimension, split_quantity

#: The relative step of the central difference (a value given to 3-4 digits moves smoothly over it).
STEP = 0.01
#: The factors of a value that states no range: half and twice it.
FACTORS = (0.5, 2.0)
DECAY = "decay_rate"
WORST = "worst_limit_margin"
CAR = "vehicle_worst_limit_margin"
#: What the study measures at each point, and what it leaves to the stages (in the JSON and the report).
MEASURES = ("the car's decay rate -max Re(lambda) of its certified loop (eigenvalues), every limit of every channel by the "
            "pure check (its verdict and its margin to its bound) and, at the range's ends, the car's limits at every magnet "
            "on the problem's own delay model, the chosen design's gains held")
NOT_MEASURED = ("the nonlinear car, ride quality and the export; the car's limits at every magnet are read at the range's "
                "ends only (no derivative), on the problem's delay model (the vehicle stage refines the passing step further)")


@dataclass(frozen=True)
class Figures:
    """The verdicts at one value of an assumption: the decay rate, each limit's margin (None: a limit with a verdict and no
    margin, -inf: such a limit failing) and which limits fail. ``failure``: why this point has no figures."""

    decay_rate: float | None
    margins: dict  # LimitKey -> relative margin to its bound
    violated: frozenset = frozenset()  # the LimitKeys that fail
    failure: str | None = None
    car_margins: dict | None = None  # the car's limits at every magnet (key without the magnet -> margin); None: not read

    def metric(self, name) -> float | None:
        if self.failure is not None:
            return None
        if name == DECAY:
            return self.decay_rate
        if name == WORST:
            known = [m for m in self.margins.values() if m is not None]
            return min(known) if known else None
        if name == CAR:
            known = [m for m in (self.car_margins or {}).values() if m is not None]
            return min(known) if known else None
        value = self.margins.get(name)
        return None if value is None else float(value)


@dataclass(frozen=True)
class Sensitivity:
    """One assumed value and what the verdicts do over its range (SI)."""

    key: str
    why: str
    nominal: float | list | None  # the key's SI value (a list for an array of tables' distinct values)
    points: list  # [{"value", "factor", "figures"}]: the range's ends
    derivative: dict  # metric -> d metric / d value (SI; a key of one value only)
    log_derivative: dict  # metric -> d metric / d ln value
    influence: float | None  # inf where a verdict flips or the car turns unstable
    influence_metric: str | None
    flips: tuple = ()  # labels of the limits whose verdict differs from the problem's at some end of the range
    moves: bool = True  # whether any measured figure moves over the range
    failure: str | None = None
    change: float | None = None  # the largest finite change of a figure over the range (influence without the flips)
    unstable: bool = False  # the car turns unstable at an end of the range

    def to_dict(self, labels: dict) -> dict:
        def named(d):
            return {labels.get(k, k): v for k, v in d.items()}
        try:
            kind = key_spec(self.key).kind
        except KeyError:
            kind = None
        unit = kind.si_unit if isinstance(kind, Dimension) else "1"
        metric_units = {labels[m]: RATE if m == DECAY else "1" for m in labels}
        units = {"nominal": unit, "metrics": metric_units, "log_derivative": metric_units,
                 "derivative": {m: (u if unit == "1" else f"({u})/({unit})" if u != "1" else f"1/({unit})") for m, u in metric_units.items()}}
        return {"key": self.key, "why": self.why, "nominal": self.nominal, "failure": self.failure, "units": units,
                "points": [{"value": p["value"], "factor": p["factor"], "failure": p["figures"].failure,
                            "metrics": named({k: p["figures"].metric(k) for k in labels}),
                            "limits_violated": None if p["figures"].failure else len(p["figures"].violated)} for p in self.points],
                "derivative": named(self.derivative), "log_derivative": named(self.log_derivative),
                "influence": self.influence, "influence_metric": labels.get(self.influence_metric, self.influence_metric),
                "largest_change": self.change, "verdict_flips": list(self.flips), "turns_unstable": self.unstable,
                "moves_measured_figures": self.moves}


@dataclass
class SensitivityStudy:
    """Every assumption's sensitivity for one design, ranked by influence (largest first)."""

    design: str
    entries: list = field(default_factory=list)
    labels: dict = field(default_factory=dict)  # metric -> its name in the JSON
    nominal: dict = field(default_factory=dict)  # metric name -> value at the problem's values
    failure: str | None = None  # why nothing could be measured (the design's figures at the problem's own values failed)
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return {"design": self.design, "measures": MEASURES, "metrics": list(self.labels.values()), "nominal": self.nominal,
                "not_measured": NOT_MEASURED, "failure": self.failure, "step": STEP, "factors": list(FACTORS),
                "entries": [e.to_dict(self.labels) for e in self.entries], "time_s": self.seconds,
                "units": {"nominal": "the key's SI unit", "derivative": "metric unit per SI unit of the key",
                          "log_derivative": "metric unit", DECAY: "1/s", "margins": "1 (relative to the bound)",
                          "influence": "1", "time_s": "s"}}


# --------------------------------------------------------------------------- moving one key


def _as_key_value(spec, raw):
    """A TOML value for key ``spec``: a whole number for an int key, a float for a number, the string for a quantity."""
    if spec.kind is int:
        return int(round(float(raw)))
    if spec.kind is float:
        return float(raw)
    return raw


def _scaled(spec, raw, factor: float):
    """A TOML value (a number, or "0.3 m") times ``factor``, written as the key takes it."""
    if isinstance(raw, bool) or not isinstance(spec.kind, Dimension) and spec.kind not in (int, float):
        raise ValueError("not a number: only numbers are moved")
    if isinstance(raw, (int, float)):
        return _as_key_value(spec, float(raw) * factor)
    number, unit = split_quantity(str(raw))
    return f"{number * factor!r} {unit}".strip()


def _nodes(document: dict, dotted: str) -> tuple[list, str]:
    """The tables of the TOML tree that hold key ``dotted`` (every entry of an array of tables) and the key's name. A
    missing table is added (its key then takes the default); a missing array of tables is an error."""
    from ..problem import SECTIONS, Records

    section, _, name = dotted.rpartition(".")
    nodes, path = [document], []
    for part in section.split("."):
        path.append(part)
        records = ".".join(path) not in SECTIONS and ".".join(path[:-1]) in SECTIONS and isinstance(
            key_spec(".".join(path)).kind, Records)
        nxt = []
        for node in nodes:
            if records:
                entries = node.get(part)
                if not entries:
                    raise ValueError(f"the problem has no [[{'.'.join(path)}]] tables to move {name} in")
                nxt += list(entries)
            else:
                nxt.append(node.setdefault(part, {}))
        nodes = [n for n in nxt if isinstance(n, dict)]
    return nodes, name


def _default_raw(dotted: str):
    """The key's default as a TOML value (SI), for an assumed key the file leaves to its default."""
    spec = key_spec(dotted)
    if not isinstance(spec.default, (int, float)) or isinstance(spec.default, bool):  # required, none, or not a number
        return None
    if isinstance(spec.kind, Dimension):
        return f"{float(spec.default)!r} {spec.kind.si_unit}" if spec.kind.si_unit != "1" else float(spec.default)
    return spec.default


def moved(problem: Problem, dotted: str, *, factor: float | None = None, value=None) -> Problem:
    """The problem with assumed key ``dotted`` times ``factor`` (every entry of an array of tables), or set to ``value``
    (written as the key's own value: "0 m", 0.1); every other key as given."""
    spec = key_spec(dotted)
    document = copy.deepcopy(problem.document)
    nodes, name = _nodes(document, dotted)
    for node in nodes:
        raw = node[name] if name in node else _default_raw(dotted)
        if raw is None:
            raise ValueError(f"{dotted} has no value to move (the problem derives it)")
        node[name] = _as_key_value(spec, value) if value is not None else _scaled(spec, raw, factor)
    return parse_document(problem.source, document)


def _si_values(problem: Problem, dotted: str) -> list[float]:
    """The key's SI value in each table that holds it (one for a plain key, one per entry of an array of tables)."""
    section, _, name = dotted.rpartition(".")
    if section in problem.sections:
        holders = [problem.section(section)]
    else:  # a key of an array of tables: "vehicle.frames" is the field frames of the section vehicle
        parent, _, records = section.rpartition(".")
        holders = list(getattr(problem.section(parent), records))
    values = [getattr(h, name, None) for h in holders]
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in values if v is not None):
        raise ValueError(f"{dotted} is not a number: only numbers are moved")
    return [float(v) for v in values if v is not None]


# --------------------------------------------------------------------------- the verdicts' figures


def figures(problem: Problem, gains: dict, *, car: bool = False) -> Figures:
    """The decay rate and every channel's limits of the design ``gains`` (channel -> [Ka, Kv, Ki, Kf]); with ``car``,
    also the car's limits at every magnet (:func:`~maglev_opt.jobs.vehicle.car_limits`), keyed without the magnet
    (the worst magnet may move with the value)."""
    from ..analysis.check import Posing
    from ..model.loop_model import loop_model
    from ..vehicle import channel_set
    from .vehicle import car_limits, certified_car, certified_loop

    controller = channel_set(problem)
    missing = [n for n in controller.names if n not in gains]
    if missing:
        return Figures(None, {}, failure=f"the moved problem has channels the design has no gains for: {', '.join(missing)}")
    design = controller.with_gains([gains[n] for n in controller.names], "held")
    model = loop_model(problem)
    built = certified_car(problem, model, design) if problem.mode != "worksheet" else None  # once, for both readings
    eig = np.linalg.eigvals(certified_loop(problem, model, design, built))
    margins, violated = {}, set()
    for ch, g in zip(design.channels, design.gains):
        for c in _checked(Posing.of(problem, model=model, **ch.tuner_options), list(g)).limits:
            key = c.key.replace(channel=ch.name) if len(design.channels) > 1 else c.key
            known = c.margin_to_bound is not None and math.isfinite(c.margin_to_bound)
            margins[key] = float(c.margin_to_bound) if known else (None if c.satisfied else -math.inf)
            if not c.satisfied:
                violated.add(key)
    car_margins = None
    if car:
        found = car_limits(problem, model, design, built)
        if found is not None:
            car_margins = {}
            for c in found:
                key = c.key.replace(module=None, car="linear")  # "car (linear): peak gap error, gust": any magnet
                car_margins[key] = c.margin_to_bound
                if not c.satisfied:
                    violated.add(key)
    return Figures(float(-eig.real.max()), margins, frozenset(violated), car_margins=car_margins)


#: The pure check's tables by what they were checked on: a moved value leaves most channels' posings as they were
#: (a frame's spring moves no body channel's plant), and the nominal point's checks, made before the study forks its
#: workers, are inherited by them (measured on the Transrapid: 20 channels at 144 points).
_CHECKS: dict = {}


def _checked(posing, gains: list):
    """``posing.check(gains)``, once per distinct (posing, gains): keyed by their pickled bytes, which hold every number
    the check reads (the loop model, the plant models, the limits); a posing that does not pickle is checked afresh."""
    import hashlib
    import pickle

    try:
        key = hashlib.sha256(pickle.dumps((posing, [float(v) for v in gains]), protocol=pickle.HIGHEST_PROTOCOL)).digest()
    except (pickle.PicklingError, TypeError, AttributeError):
        return posing.check(gains)
    if key not in _CHECKS:
        _CHECKS[key] = posing.check(gains)
    return _CHECKS[key]


def _figures_or_failure(problem_of, gains, car: bool = False) -> Figures:
    try:
        return figures(problem_of(), gains, car=car)
    except (MaglevError, ValueError, TypeError, KeyError) as exc:  # a value the problem refuses: a point without figures
        return Figures(None, {}, failure=str(exc).split("; fix:")[0])


def _plan(problem: Problem, entry) -> tuple[list, list, str | None]:
    """(the key's SI values, the range's ends as (value, factor), why it cannot be moved or None)."""
    try:
        spec = key_spec(entry.key)
        values = _si_values(problem, entry.key)
    except (KeyError, AttributeError, ValueError, TypeError) as exc:
        return [], [], str(exc) if isinstance(exc, ValueError) else f"{entry.key} is not a number: only numbers are moved"
    if isinstance(spec.kind, Dimension) or spec.kind in (int, float):
        pass
    else:
        return values, [], f"{entry.key} is not a number: only numbers are moved"
    ends = [(entry.low, None) if entry.low else (None, FACTORS[0]), (entry.high, None) if entry.high else (None, FACTORS[1])]
    if any(f is not None for _, f in ends) and values and all(v == 0 for v in values):
        return values, [], (f"{entry.key} is 0: half and twice it are 0 too; give the entry its range (low and high)")
    return values, ends, None


def sensitivity_study(problem: Problem, design, active: tuple[LimitKey, ...], *, workers: int | None = None) -> SensitivityStudy:
    """Every assumed value's sensitivity for ``design`` (a Controller with gains), ``active`` its binding limits."""
    from ..parallel import fork_map

    started = time.perf_counter()
    gains = dict(zip(design.names, (list(g) for g in design.gains)))
    car = problem.mode != "worksheet"  # worksheet mode's car carries no limits at its modules
    metrics = [DECAY, *active, WORST] + ([CAR] if car else [])
    labels = {DECAY: DECAY, WORST: WORST} | {k: k.label for k in active} | ({CAR: CAR} if car else {})
    study = SensitivityStudy(design.design, labels=labels)
    base = _figures_or_failure(lambda: problem, gains, car)
    study.nominal = {labels[m]: base.metric(m) for m in metrics}
    if base.failure is not None:
        study.failure = f"the design's figures at the problem's own values: {base.failure}"

    jobs, plans = [], []
    for entry in problem.info.assumed:
        values, ends, why = _plan(problem, entry) if base.failure is None else ([], [], study.failure)
        steps = [] if why or key_spec(entry.key).kind is int else [(None, 1 - STEP), (None, 1 + STEP)]  # no derivative of a count
        plans.append((entry, values, ends, steps, why, len(jobs)))
        # The car's limits at the range's ends only: they take a car's responses each (seconds on a frame car).
        jobs += [(entry.key, value, factor, car) for value, factor in ends] + [(entry.key, v, f, False) for v, f in steps]

    def run(job):
        key, value, factor, with_car = job
        return _figures_or_failure(lambda: moved(problem, key, factor=factor, value=value), gains, with_car)

    results = fork_map(run, jobs, workers=workers)
    for entry, values, ends, steps, why, first in plans:
        nominal = values[0] if len(set(values)) == 1 else (values or None)
        if why:
            study.entries.append(Sensitivity(entry.key, entry.why, nominal, [], {}, {}, None, None, failure=why))
            continue
        at = results[first:first + len(ends) + len(steps)]
        points = [{"value": value, "factor": factor, "figures": f} for (value, factor), f in zip(ends, at)]
        derivative, log_derivative = {}, {}
        if steps:
            down, up = at[len(ends)], at[len(ends) + 1]
            for m in metrics:
                a, b = down.metric(m), up.metric(m)
                if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)):
                    continue
                log_derivative[m] = (b - a) / (math.log1p(STEP) - math.log1p(-STEP))
                if len(set(values)) == 1 and values[0] != 0.0:  # per unit of the value: a key of one value only
                    derivative[m] = (b - a) / (2 * STEP * values[0])
        seen = [p["figures"] for p in points if p["figures"].failure is None]
        flips = sorted({k.label for f in seen for k in f.violated ^ base.violated})
        change, which = (0.0, None) if seen else (None, None)  # the largest finite change of a figure over the range
        unstable = False
        for m in metrics:
            ref = base.metric(m)
            moved_to = [v for v in (f.metric(m) for f in seen) if v is not None]
            if ref is None or not moved_to or not math.isfinite(ref):
                continue
            finite = [v for v in moved_to if math.isfinite(v)]
            if m == DECAY:
                unstable |= ref > 0 and any(v <= 0 for v in moved_to)
                step = max(abs(v - ref) for v in finite) / abs(ref) if finite and ref else 0.0
            else:
                step = max((abs(v - ref) for v in finite), default=0.0)
            if step > change or which is None:
                change, which = step, m
        moves = bool(flips) or any(f.decay_rate != base.decay_rate or f.margins != base.margins
                                   or f.car_margins != base.car_margins for f in seen)
        influence = None if not seen else math.inf if (flips or unstable) else change if moves else 0.0
        failure = points[0]["figures"].failure if not seen else None
        study.entries.append(Sensitivity(entry.key, entry.why, nominal, points, derivative, log_derivative, influence,
                                         which if moves else None, tuple(flips), moves, failure, change, unstable))
    # A verdict that flips (or a car that turns unstable) first, more flips before fewer; then the largest change.
    study.entries.sort(key=lambda e: (e.influence is not None, e.unstable, len(e.flips), e.change or 0.0), reverse=True)
    study.seconds = time.perf_counter() - started
    return study
