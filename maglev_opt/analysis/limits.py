"""The limits a problem poses on one loop, as typed data, and the table a check fills in.

A :class:`LimitSpec` is built once from a problem: every limit as a :class:`LimitItem` (its
:class:`~maglev_opt.results.LimitKey`, bound, sense, unit and the accuracy its value is known to), the scenarios
the time limits read, the objective. The pure check (:func:`maglev_opt.analysis.check.check`) evaluates it for one
design at every model of a :class:`~maglev_opt.model.uncertainty.ModelSet` and returns a :class:`LimitTable`: one
:class:`~maglev_opt.results.Limit` per item, the worst over the models, with the per-model values beside it. The tuner
poses the same items as rows, so the NLP and the check read every limit the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..results import RATE, Limit, LimitKey

__all__ = ["ACCURACY", "LimitItem", "LimitSpec", "LimitTable", "TIME_KINDS", "FREQUENCY_KINDS", "POLE_KINDS",
           "normalized_violation", "max_violation", "magnet_limits", "time_kinds"]

#: The time limit each peak output of a loop carries (``LoopStructure.peak_outputs``): the hybrid magnet's control
#: coil and superconducting ramp rate; a normal-conducting magnet's whole current, voltage, flux density and the
#: current's rate the voltage drives.
_TIME_KIND_OF = {"hybrid": {"gap_error": "gap_error", "coil_ampere_turns": "coil_current", "sc_ramp_rate": "sc_ramp_rate"},
                 "normal_conducting": {"gap_error": "gap_error", "coil_ampere_turns": "current_swing", "current_rate": "current_rate",
                                       "voltage": "voltage", "flux_density": "flux_density"}}
#: Every time limit's kind (a limit of one of these is read on a scenario's peak).
TIME_KINDS = ("gap_error", "coil_current", "sc_ramp_rate", "current_swing", "current_rate", "voltage", "flux_density")


def time_kinds(structure) -> tuple[str, ...]:
    """The time limits' kinds of a loop, in the order of its peak outputs (``structure.peak_outputs``)."""
    return tuple(_TIME_KIND_OF[structure.magnet][o] for o in structure.peak_outputs)
FREQUENCY_KINDS = ("Ms", "phase_margin", "delay_margin", "gain_margin_upper", "gain_margin_lower")
POLE_KINDS = ("damping", "decay_rate")

#: The relative accuracy each value is stated to, and kept to spare by a satisfied limit (Limit.value_tolerance).
#: Time peaks through the accurate delay model (a Pade approximant of high order, check.TIME_PADE_ORDER): a smooth output
#: (the gap, a lagged coil) to 1e-9; a row given before the delay (the ramp rate, an ideal coil), whose peak follows the
#: delayed signal's kink closely, to 2e-5 (measured 6e-6 against order 48 on the worksheet's loop; the check measures
#: it again at every design against a higher order and widens the tolerance where it is exceeded). Frequency figures
#: with the exact e^{-jwT} to 1e-12, pole figures (the problem's own delay model) to 1e-12.
ACCURACY = {"smooth": 1e-9, "delayed": 2e-5, "frequency": 1e-12, "poles": 1e-12}


@dataclass(frozen=True)
class LimitItem:
    """One limit a problem poses: ``value <= bound`` ("upper") or ``value >= bound`` ("lower"), in ``unit`` (SI)."""

    key: LimitKey
    bound: float
    sense: str
    unit: str
    strict: bool = False  # stability: the spectral abscissa strictly below 0


@dataclass(frozen=True)
class LimitSpec:
    """Every limit of a problem on one loop, the scenarios its time limits read, and the objective.

    ``closed_form``: the worksheet's spec posed as equations (tune.closed_form): only stability is a limit there.
    """

    items: tuple[LimitItem, ...]
    scenarios: tuple  # the base scenarios (analysis.responses.Scenario), each with its sign variants
    descent_duration: float
    objective: str
    verify_tolerance: float
    closed_form: bool = False
    magnet: str = "hybrid"

    @classmethod
    def of(cls, problem, *, closed_form: bool | None = None) -> LimitSpec:
        """The limits of ``problem``'s [constraints] and [limits] on its loop (closed-form mode: stability only)."""
        from .responses import worksheet_scenarios

        tune, lim = problem.section("tune"), problem.section("constraints")
        closed = tune.closed_form if closed_form is None else closed_form
        scenarios = worksheet_scenarios(problem)
        items = [LimitItem(LimitKey("stability"), 0.0, "upper", RATE, strict=True)]
        magnet = problem.section("magnet")
        if not closed:
            gaps = {"gust": lim.gust_gap, "descent": lim.descent_gap, "step": lim.step_gap, "combined": lim.combined_gap}
            for s in scenarios:
                for kind, bound, unit in (*magnet_limits(problem), ("gap_error", gaps.get(s, 0.0), "m")):
                    if bound > 0:
                        items.append(LimitItem(LimitKey(kind, s), bound, "upper", unit))
            for kind, bound, sense, unit in (("Ms", lim.max_sensitivity, "upper", "1"), ("phase_margin", lim.phase_margin, "lower", "rad"),
                                             ("delay_margin", lim.delay_margin, "lower", "s"),
                                             ("gain_margin_upper", lim.gain_margin_upper, "lower", "1"),
                                             ("gain_margin_lower", lim.gain_margin_lower, "upper", "1"),
                                             ("damping", lim.damping_min, "lower", "1"), ("decay_rate", lim.decay_rate_min, "lower", RATE)):
                if bound > 0:
                    items.append(LimitItem(LimitKey(kind), bound, sense, unit))
        return cls(tuple(items), tuple(scenarios.values()), problem.scenarios.descent.duration,
                   "" if closed else tune.objective, tune.verify_tolerance, closed, magnet.kind)

    def of_kind(self, *kinds) -> tuple[LimitItem, ...]:
        return tuple(i for i in self.items if i.key.kind in kinds)

    @property
    def scenario_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.scenarios)

    def objective_scenario(self) -> tuple[str, str] | None:
        """(scenario, time kind) of a peak objective, None for the others."""
        current = "current_swing" if self.magnet == "normal_conducting" else "coil_current"
        return {"peak_gap_gust": ("gust", "gap_error"), "peak_coil_combined": ("combined", current)}.get(self.objective)


def magnet_limits(problem) -> tuple[tuple[str, float, str], ...]:
    """(kind, bound, unit) of the magnet's time limits in every scenario (a bound of 0: none), the module loop's and the
    vehicle's modules' alike.

    The hybrid magnet's: its control coil (limits.coil_ampere_turns, when constraints.coil_limit_scenarios = "all")
    and its superconductor's ramp rate. A normal-conducting magnet's, each on the deviation from the operating point
    (the peaks are of |deviation|, so each bound is the headroom on the tighter side):

    - the whole current 0 <= I0 + dI <= I_max (the chopper drives the current one way; below zero the force would
      grow again, not fall): dI within N min(I0, I_max - I0) ampere-turns, the tighter of the two sides (the flux
      density's lower side, B >= 0, is the current's);
    - the chopper's voltage |R I0 + dV| <= V_max: dV within V_max - R I0;
    - the flux density B0 + dB <= B_sat: dB within B_sat - B0;
    - the current's rate the voltage drives, (dV - R dI) / L0, within N (V_max - R I_max) / L(z_min): the rate the
      chopper can deliver at every current up to I_max and at the smallest gap the gap limits allow (the largest
      inductance, L0 z0 / z_min; z_min the nominal gap without a gap limit).
    """
    from ..schema.magnet import normal_conducting_coil

    lim = problem.section("constraints")
    if not problem.section("magnet").normal_conducting:
        return (("coil_current", problem.limits.coil_ampere_turns if lim.coil_limit_scenarios == "all" else 0.0, "A"),
                ("sc_ramp_rate", problem.limits.superconductor_ramp_rate, "A/s"))
    coil = normal_conducting_coil(problem.section("magnet"), problem.plant)
    smallest = coil.nominal_gap - max(lim.gust_gap, lim.descent_gap, lim.step_gap, lim.combined_gap)
    rate = coil.turns * (coil.voltage_limit - coil.resistance * coil.current_limit) / coil.inductance_at(max(smallest, 1e-3 * coil.nominal_gap))
    headroom = min(coil.bias_current, coil.current_limit - coil.bias_current)
    return (("current_swing", coil.turns * headroom, "A"),
            ("voltage", coil.voltage_limit - coil.bias_voltage, "V"),
            ("flux_density", coil.saturation_flux_density - coil.bias_flux_density, "T"),
            ("current_rate", rate, "A/s"))


@dataclass(frozen=True)
class LimitTable:
    """What :func:`~maglev_opt.analysis.check.check` found for one design: every limit (worst over the models), the
    per-model values behind each, the per-model entries the reports print, the worst robustness figures and the
    objective (from the check, never the NLP)."""

    limits: tuple[Limit, ...]
    values: dict = field(repr=False)  # LimitKey -> (M,) values (NaN where a model does not carry the limit)
    models: tuple[dict, ...] = field(repr=False)
    robustness: dict = field(repr=False)
    objective: float | None
    gains: tuple[float, float, float, float]

    def __iter__(self):
        return iter(self.limits)

    def __len__(self) -> int:
        return len(self.limits)

    def __getitem__(self, key: LimitKey) -> Limit:
        for c in self.limits:
            if c.key == key:
                return c
        raise KeyError(key)

    def get(self, key: LimitKey) -> Limit | None:
        return next((c for c in self.limits if c.key == key), None)

    @property
    def violated(self) -> list[Limit]:
        return [c for c in self.limits if not c.satisfied]

    @property
    def satisfied(self) -> bool:
        return not self.violated

    @property
    def stable(self) -> bool:
        return self[LimitKey("stability")].satisfied

    def max_violation(self) -> float:
        return max_violation(self.limits)

    def to_dict(self) -> dict:
        return {"limits": [c.to_dict() for c in self.limits], "models": list(self.models), "robustness": self.robustness,
                "objective": self.objective}

    def to_dataframe(self, units: str = "display", *, display=None):
        """The limits as a pandas DataFrame (:func:`~maglev_opt.results.limits_dataframe`): display units (``display``: a
        Problem or its DisplayUnits; default ``[display]``'s defaults), models by name; ``units="si"``: SI, models by index."""
        from ..results import limits_dataframe

        return limits_dataframe(self.limits, units=units, display=display, models=self.models)


def normalized_violation(limit: Limit) -> float:
    """How far past its bound a limit is, relative (value / bound - 1 for an upper bound, bound / value - 1 for a
    lower one; <= 0 where it holds), the value taken as far to the wrong side as its tolerance allows; inf for a value
    that could not be computed or a violated bound of 0 (stability)."""
    value, bound = limit.value, limit.bound
    if math.isnan(value):
        return math.inf
    if bound == 0 or (limit.sense == "lower" and value <= 0):
        return 0.0 if limit.satisfied else math.inf
    if limit.sense == "upper":
        return value * (1 + limit.value_tolerance) / bound - 1.0
    return bound / (value * (1 - limit.value_tolerance)) - 1.0


def max_violation(limits) -> float:
    """The largest normalized violation over ``limits`` (<= 0: every one holds)."""
    return max((normalized_violation(c) for c in limits), default=-math.inf)


def worst_index(values: np.ndarray, sense: str) -> int:
    """The model with the worst value (NaN counts as the worst: a figure that could not be computed is not hidden)."""
    if np.any(np.isnan(values)):
        return int(np.flatnonzero(np.isnan(values))[0])
    return int(np.argmax(values) if sense == "upper" else np.argmin(values))
