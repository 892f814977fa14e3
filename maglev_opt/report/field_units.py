"""The SI unit of every number the report reads from summary.json: one table of path patterns, each saying where its unit is declared.

The results already declare their units: the ``units`` maps stored in the summary (``summary_units()`` at
the top, each vehicle design's, the export's, the car's), each Limit's own ``unit`` field, the problem
file's schema (a key's dimension) and ``si(...)`` field metadata. A row of :data:`FIELDS` points at one of
those declarations; it states a unit itself only where no result declares one, and says what the number is.
The report takes every number's SI unit from here, never from its call site.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass, field

from ..model.closed_loop import OUTPUT_UNITS
from ..problem import schema_reference
from ..results import RATE, Limit, units_of

__all__ = ["FIELDS", "OBJECTIVE_UNITS", "OPTIONAL", "FieldUnit", "SummaryUnits", "value_at"]

#: SI unit of each tune.objective's value.
OBJECTIVE_UNITS = {"peak_gap_gust": "m", "peak_coil_combined": "A", "ise_gust": "m^2 s", "max_decay_rate": RATE}
_LIMIT_UNITS = units_of(Limit)
#: ``{i}``: segment i of the field's path (negative: from its end); ``{:i}``: the path before segment i.
_PLACEHOLDER = re.compile(r"\{(:?)(-?\d+)\}")


@dataclass(frozen=True)
class FieldUnit:
    """Where the SI unit of the fields matching ``pattern`` is declared.

    ``pattern`` is a summary path, ``*`` standing for one segment (a key or a list index). Exactly one of:

    ``declared``
        the path in the summary that holds the unit: a units map stored there, or a Limit's own ``unit``
        (``{:-1}/unit``); ``{i}`` and ``{:i}`` are filled from the field's own path (see ``_PLACEHOLDER``);
    ``key``
        the problem-file key whose schema gives the unit (``{i}`` likewise);
    ``named_by``
        the path of the name that picks the unit from ``units`` (the objective's name);
    ``unit``
        the unit itself, where no result declares one; ``why`` says what the number is.
    """

    pattern: str
    declared: str | None = None
    key: str | None = None
    named_by: str | None = None
    units: dict = field(default_factory=dict)
    unit: str | None = None
    why: str = ""

    def __post_init__(self):
        if sum(x is not None for x in (self.declared, self.key, self.named_by, self.unit)) != 1:
            raise ValueError(f"{self.pattern}: give exactly one of declared, key, named_by, unit")

    def matches(self, parts: list[str]) -> bool:
        """Segment by segment: ``*`` is any one segment, ``*_z`` any one ending in ``_z`` (a frame's coordinate)."""
        mine = self.pattern.split("/")
        return len(mine) == len(parts) and all(m in ("*", p) or (m.startswith("*_") and p.endswith(m[1:])) for m, p in zip(mine, parts))

    def _template(self) -> str:
        return self.declared or self.key or self.named_by or ""

    def fill(self, parts: list[str]) -> str:
        """The template with the field's path segments filled in."""
        def one(m: re.Match) -> str:
            i = int(m.group(2))
            return "/".join(parts[:i]) if m.group(1) else parts[i]
        return _PLACEHOLDER.sub(one, self._template())

    def segments_used(self, n: int) -> set[int]:
        """Which segments of an n-segment path the declaration depends on (a Limit row's index does)."""
        used: set[int] = set()
        for colon, i in _PLACEHOLDER.findall(self._template()):
            used.update(range(n)[:int(i)] if colon else {int(i) % n})
        return used


def _certificate(loop: str) -> list[FieldUnit]:
    """One loop's certificate (the design's, or a modal design's channel's): the top-level map for what it declares."""
    return [
        FieldUnit(f"{loop}/decay_rate", declared="units/certificate/decay_rate"),
        FieldUnit(f"{loop}/spectral_abscissa", declared="units/certificate/spectral_abscissa"),
        FieldUnit(f"{loop}/hinf/*/bound", declared="units/certificate/hinf/{-2}"),
        FieldUnit(f"{loop}/hinf/*/exact", declared="units/certificate/hinf/{-2}"),
        FieldUnit(f"{loop}/solver/time_s", declared="units/certificate/solver/time_s"),
        FieldUnit(f"{loop}/verification/margin", unit="1",
                  why="the proven lower bound on the LMI residual's smallest eigenvalue, in the certificate's scaling"),
        FieldUnit(f"{loop}/robust/decay_rate", declared="{:-2}/units/robust/decay_rate"),
        FieldUnit(f"{loop}/robust/n_vertices", unit="1", why="the number of vertices of the uncertainty box"),
        FieldUnit(f"{loop}/robust/box/factors/*/*", unit="1", why="factors on the nominal value (the certificate's map: robust.box)"),
        FieldUnit(f"{loop}/robust/largest_box/box/factors/*/*", unit="1", why="factors on the nominal value"),
        FieldUnit(f"{loop}/robust/largest_box/scale", unit="1", why="a factor on the problem's box"),
    ]


def _vehicle(b: str = "vehicle/*") -> list[FieldUnit]:
    """One design on the 12-module car: its own units map, ``vehicle/<design>/units``."""
    own = "vehicle/{1}/units"
    origin = f"{b}/certificate/decay_rate_origin"
    return [
        FieldUnit(f"{b}/states", unit="1", why="the number of states of the coupled loop"),
        FieldUnit(f"{b}/stability/spectral_abscissa", declared=f"{own}/spectral_abscissa"),
        FieldUnit(f"{b}/spectral_abscissa", declared=f"{own}/spectral_abscissa"),
        FieldUnit(f"{b}/certificate/decay_rate", declared=f"{own}/decay_rate"),
        FieldUnit(f"{origin}/eigenvalue/re", unit=RATE, why="the real part of an eigenvalue (results.RATE)"),
        FieldUnit(f"{origin}/eigenvalue/im", unit="rad/s", why="the imaginary part of an eigenvalue (a frequency, results.RATE's note)"),
        FieldUnit(f"{origin}/dominant_share", unit="1", why="a share of the mode's kinetic energy"),
        FieldUnit(f"{origin}/held_by/*", unit="1", why="a share of the slowest mode's passive elastic energy"),
        FieldUnit(f"{origin}/damped_by/*", unit="1", why="a share of the slowest mode's passive dissipation"),
        FieldUnit(f"{b}/gains/*/*", declared=f"{own}/gains/{{4}}"),
        FieldUnit(f"{b}/gains/*", declared=f"{own}/gains/{{3}}"),
        FieldUnit(f"{b}/lift/heave_per_gap", declared=f"{own}/lift/heave_per_gap"),
        # The ratio heave_per_gap should have (1/cos of the cant): the same quantity.
        FieldUnit(f"{b}/lift/expected_heave_per_gap", declared=f"{own}/lift/heave_per_gap"),
        FieldUnit(f"{b}/limits/*/value", declared="{:-1}/unit"),
        FieldUnit(f"{b}/limits/*/bound", declared="{:-1}/unit"),
        FieldUnit(f"{b}/limits/*/time", unit=_LIMIT_UNITS["time"], why="Limit.time (its si() metadata)"),
        FieldUnit(f"{b}/limits/*/plateau_from", unit=_LIMIT_UNITS["plateau_from"], why="Limit.plateau_from (its si() metadata)"),
        FieldUnit(f"{b}/motions/step_passing/on_the_problems_delay_model/*/value", declared="{:-1}/unit"),
        FieldUnit(f"{b}/motions/step_passing/on_the_problems_delay_model/*/module", unit="1", why="the magnet's number"),
        FieldUnit(f"{b}/modes/force_free/copies", unit="1", why="the number of copies of the bare controller"),
        FieldUnit(f"{b}/modes/modes/*/spectral_abscissa", declared=f"{own}/modes/spectral_abscissa"),
        FieldUnit(f"{b}/modes/modes/*/frequency_hz", declared=f"{own}/modes/frequency_hz"),
        FieldUnit(f"{b}/modes/modes/*/mass_factor", declared=f"{own}/modes/factors"),
        FieldUnit(f"{b}/modes/modes/*/stiffness_factor", declared=f"{own}/modes/factors"),
        FieldUnit(f"{b}/modes/modes/*/states", unit="1", why="the number of states of the mode's loop"),
        FieldUnit(f"{b}/motions/*/*/time", declared=f"{own}/motions/time"),
        FieldUnit(f"{b}/motions/*/gaps/peak", declared=f"{own}/gaps"),
        # z_rel is the heave z less the mean guideway height under the modules: z's unit.
        FieldUnit(f"{b}/motions/*/z_rel/peak", declared=f"{own}/motions/z"),
        FieldUnit(f"{b}/motions/*/per_module/gap_error/*/peak", unit=OUTPUT_UNITS["gap_error"], why="each module loop's gap error output"),
        FieldUnit(f"{b}/motions/*/per_module/coil/*/peak", unit=OUTPUT_UNITS["coil_ampere_turns"],
                  why="each module loop's control-coil ampere-turns output"),
        # A frame's coordinates (f1_z, f1_phi, ...): in the unit of the body's coordinate of the same name.
        *(FieldUnit(f"{b}/motions/*/*_{d}/peak", declared=f"{own}/motions/{d}") for d in ("z", "y", "phi", "theta", "psi")),
        FieldUnit(f"{b}/motions/*/*/peak", declared=f"{own}/motions/{{4}}"),
        FieldUnit(f"{b}/nonlinear/*/*", declared=f"{own}/nonlinear/{{4}}"),
        FieldUnit(f"{b}/nonlinear_vehicle/small_signal/scenarios/*/*", unit="1",
                  why="the nonlinear car's difference to the linear one, relative to the linear peak"),
        FieldUnit(f"{b}/nonlinear_vehicle/small_signal/tolerance", unit="1", why="the relative agreement asked for"),
        FieldUnit(f"{b}/nonlinear_vehicle/scenarios/*/*", declared=f"{own}/nonlinear_vehicle/{{5}}"),
        FieldUnit(f"{b}/modes/unactuated/*/*", declared="vehicle/{1}/modes/unactuated/{4}/units/{5}"),
        FieldUnit(f"{b}/ride/frame_body_trade/points/*/*", declared="vehicle/{1}/ride/frame_body_trade/units/{6}"),
        FieldUnit(f"{b}/ride/frame_body_trade/speed", declared="vehicle/{1}/ride/frame_body_trade/units/speed"),
        FieldUnit(f"{b}/ride/*/exact/*", declared=f"{own}/ride/{{5}}"),
        FieldUnit(f"{b}/ride/*/monte_carlo/*", declared=f"{own}/ride/{{5}}"),
        FieldUnit(f"{b}/ride/*/speed", declared=f"{own}/ride/speed"),
        FieldUnit(f"{b}/stability/marginal_modes/count", unit="1", why="the number of marginal (force-free) integrators"),
        FieldUnit(f"{b}/stability/marginal_modes/wander_at_speed/rms_force_free_sc_ampere_turns/*",
                  declared=f"{own}/wander_at_speed/rms_force_free_sc_ampere_turns"),
        FieldUnit(f"{b}/stability/marginal_modes/wander_at_speed/speed", declared=f"{own}/wander_at_speed/speed"),
    ]


def _sampled_tuning(iteration: str) -> list[FieldUnit]:
    """One NLP solve of the tuner against the sampled loop (``iterations/<i>``, or ``iterations/<channel>/<i>``)."""
    return [
        FieldUnit(f"{iteration}/iteration", unit="1", why="the solve's number"),
        FieldUnit(f"{iteration}/worst_margin_to_bound", unit=_LIMIT_UNITS["margin_to_bound"], why="relative, as Limit.margin_to_bound"),
        FieldUnit(f"{iteration}/nlp_bounds/*/nlp_bound", declared="{:-1}/unit"),
        FieldUnit(f"{iteration}/nlp_bounds/*/factor", unit="1", why="the factor the bound was tightened by"),
    ]


#: Every number the report shows, first matching row wins (specific rows before the general ones they refine).
FIELDS: tuple[FieldUnit, ...] = (
    FieldUnit("exit_code", unit="1", why="the process exit code"),
    FieldUnit("seconds", declared="units/seconds"),
    FieldUnit("stages/*/seconds", declared="units/stages/seconds"),
    FieldUnit("slips/*/slip", unit="1", why="the slip's number in the worksheet"),
    FieldUnit("problem/car/magnets", unit="1", why="the number of magnets (the worksheet's modules)"),
    FieldUnit("problem/car/frames", unit="1", why="the number of levitation frames"),
    # What rests on each assumption (jobs.assumptions): each entry declares its own units.
    FieldUnit("assumptions/*/sensitivities/points/*/metrics/*", declared="assumptions/{1}/sensitivities/units/metrics/{6}"),
    FieldUnit("assumptions/*/sensitivities/derivative/*", declared="assumptions/{1}/sensitivities/units/derivative/{4}"),
    FieldUnit("assumptions/*/sensitivities/log_derivative/*", declared="assumptions/{1}/sensitivities/units/log_derivative/{4}"),
    FieldUnit("assumptions/*/sensitivities/nominal", declared="assumptions/{1}/sensitivities/units/nominal"),
    FieldUnit("assumptions/*/sensitivities/nominal/*", declared="assumptions/{1}/sensitivities/units/nominal"),
    FieldUnit("assumptions/*/sensitivities/points/*/factor", unit="1", why="a factor on the assumed value"),
    FieldUnit("assumptions/*/sensitivities/influence", unit="1", why="the largest change over the range: relative (decay rate) or a margin's"),
    FieldUnit("assumptions/*/sensitivities/largest_change", unit="1", why="the largest change over the range: relative (decay rate) or a margin's"),
    FieldUnit("assumptions/*/sensitivities/points/*/limits_violated", unit="1", why="the number of limits that fail there"),
    FieldUnit("assumption_study/nominal/decay_rate", unit=RATE, why="the car's decay rate -max Re(lambda) (results.RATE)"),
    FieldUnit("assumption_study/nominal/*", unit="1", why="a limit's margin relative to its bound"),
    FieldUnit("assumption_study/time_s", unit="s", why="the study's wall time"),
    FieldUnit("assumption_study/step", unit="1", why="the central difference's relative step"),
    FieldUnit("assumption_study/factors/*", unit="1", why="the factors of a value that states no range"),
    FieldUnit("problem/scenarios/*/*", key="scenarios.{2}.{3}"),
    FieldUnit("problem/limits/*", key="limits.{2}"),
    FieldUnit("problem/magnet/*", declared="problem/magnet/units/{2}"),
    FieldUnit("problem/uncertainty/*", key="uncertainty.{2}"),
    FieldUnit("analytic/plant/*", declared="units/analytic/plant/{2}"),
    FieldUnit("analytic/spec/*", declared="units/analytic/spec/{2}"),
    FieldUnit("analytic/loop/*", key="loop.{2}"),
    FieldUnit("analytic/gains/*", declared="units/analytic/gains/{2}"),
    FieldUnit("analytic/spectral_abscissa", declared="units/analytic/spectral_abscissa"),
    FieldUnit("analytic/scenarios/*/*", declared="units/analytic/scenarios/{3}"),
    FieldUnit("tune/gains/*", declared="units/tune/gains/{2}"),
    FieldUnit("tune/nominal/spectral_abscissa", declared="units/tune/nominal/spectral_abscissa"),
    FieldUnit("tune/nominal/scenarios/*/*", declared="units/tune/nominal/scenarios/{4}"),
    FieldUnit("tune/channels/*/gains/*", declared="units/tune/gains/{4}"),
    FieldUnit("tune/channels/*/nominal/spectral_abscissa", declared="units/tune/nominal/spectral_abscissa"),
    FieldUnit("tune/channels/*/channel/mass_factor", unit="1", why="the channel's mode mass per module over the module's share"),
    FieldUnit("tune/constraints/*/value", declared="{:-1}/unit"),
    FieldUnit("tune/constraints/*/bound", declared="{:-1}/unit"),
    FieldUnit("tune/constraints/*/nlp_value", declared="{:-1}/unit"),
    FieldUnit("tune/constraints/*/model", unit="1", why="the index of the worst model in the model set"),
    FieldUnit("tune/constraints/*/time", unit=_LIMIT_UNITS["time"], why="Limit.time (its si() metadata)"),
    FieldUnit("tune/constraints/*/plateau_from", unit=_LIMIT_UNITS["plateau_from"], why="Limit.plateau_from (its si() metadata)"),
    # Closed-form mode poses no objective (the name is empty) and reports 0.
    FieldUnit("tune/objective", named_by="tune/objective_name", units={**OBJECTIVE_UNITS, "": "1"}),
    FieldUnit("tune/robustness/*", declared="units/tune/robustness/{2}"),
    FieldUnit("tune/solver/iterations", unit="1", why="the NLP solver's iteration count (SLSQP's, summed over the rows' rounds; IPOPT's in closed-form mode)"),
    FieldUnit("tune/solver/*", declared="units/tune/solver/{2}"),
    FieldUnit("robustness/*/channels/*/*", declared="units/robustness/{4}"),
    FieldUnit("robustness/*/*", declared="units/robustness/{2}"),
    *_certificate("certificate/*"),
    *_certificate("certificate/*/channels/*"),
    *_vehicle(),
    FieldUnit("sweep/points", unit="1", why="the number of grid points"),
    FieldUnit("sweep/computed", unit="1", why="the number of points this run evaluated"),
    FieldUnit("sweep/skipped", unit="1", why="the number of points already stored (resumed)"),
    FieldUnit("sweep/status_counts/*", unit="1", why="the number of points with that status"),
    FieldUnit("sweep/seconds", unit="s", why="the sweep's wall time (SweepResult.seconds)"),
    FieldUnit("sweep/grid/axes/*/from", declared="{:-1}/unit"),
    FieldUnit("sweep/grid/axes/*/to", declared="{:-1}/unit"),
    FieldUnit("sweep/grid/axes/*/points", unit="1", why="the number of points along the axis"),
    FieldUnit("export/continuous/*", declared="export/units/continuous/{2}"),
    FieldUnit("export/discrete/*", declared="export/units/discrete/{2}"),
    FieldUnit("export/channels/*/continuous/*", declared="export/units/continuous/{4}"),
    FieldUnit("export/channels/*/discrete/*", declared="export/units/discrete/{4}"),
    FieldUnit("export/channels/*/spectral_radius", declared="export/units/spectral_radius"),
    FieldUnit("export/spectral_radius", declared="export/units/spectral_radius"),
    FieldUnit("export/designs/*/limits/*/value", declared="{:-1}/unit"),
    *_sampled_tuning("export/designs/*/iterations/*"),
    *_sampled_tuning("export/designs/*/iterations/*/*"),
    FieldUnit("export/sample_rate_hz", declared="export/units/sample_rate_hz"),
    FieldUnit("export/computation_delay", unit="1", why="the computation delay in sample periods"),
    FieldUnit("export/host/max_relative_error", declared="export/units/host/max_relative_error"),
    FieldUnit("export/host/tolerance", declared="export/units/host/max_relative_error"),  # the bound on that error
    FieldUnit("export/host/float_max_relative_error", declared="export/units/host/float_max_relative_error"),
    FieldUnit("export/host/float_bound", declared="export/units/host/float_max_relative_error"),  # the bound on that error
    FieldUnit("export/target/max_ulp", declared="export/units/target/max_ulp"),
    FieldUnit("export/target/ulp_bound", declared="export/units/target/max_ulp"),  # the bound on that distance
    FieldUnit("export/target/steps", unit="1", why="the number of steps run on the target"),
    FieldUnit("export/target/*", declared="export/units/target/{2}"),
    FieldUnit("export/flops/total", unit="1", why="floating-point operations per step"),
    FieldUnit("export/inter_sample/*/*", declared="export/units/inter_sample/{3}"),
    FieldUnit("export/sweep/lowest_rate_meeting_limits_hz", declared="export/units/sweep/sample_rate_hz"),
    FieldUnit("export/sweep/lowest_rate_meeting_limits_nominal_hz", declared="export/units/sweep/sample_rate_hz"),
    FieldUnit("export/car/scenarios/*/*/*/*", declared="export/car/units/{5}"),
)

#: Parts of the summary that may be absent (or empty) in a complete run, and why. A number under one of them that
#: is missing is shown n/a and that is right; a number missing anywhere else is a renamed or lost key.
OPTIONAL = {
    "tune": "the tune stage is skipped (no [tune] table) or failed before it produced a result",
    "tune/robustness": "the tuner evaluates the margins only when a limit of the problem needs them (else {})",
    "robustness/tuned": "there is no tuned design to break the loop of",
    # An unstable design on the vehicle has no responses or ride figures (they would diverge): the comparison table of
    # the designs shows them n/a (the transrapid section's decentralized closed form).
    **{f"vehicle/{design}/ride/vehicle_heave_in_unison": "the design is unstable on the vehicle: no ride figures of the car"
       for design in ("analytic", "tuned", "analytic_modal")},
}


@functools.cache
def _key_units() -> dict[str, str]:
    return {row["key"]: row["unit"] for row in schema_reference()}


def value_at(summary: dict, path: str, default=None):
    """The value at ``path`` ("a/b/0/c"), ``default`` where the path leads nowhere (a key that is not there)."""
    node = summary
    for part in path.split("/"):
        if isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        elif isinstance(node, dict) and part in node:
            node = node[part]
        else:
            return default
    return node


@functools.lru_cache(maxsize=4096)  # a page asks for each of its ~1500 paths two or three times
def _rule(path: str) -> FieldUnit | None:
    parts = path.split("/")
    return next((r for r in FIELDS if r.matches(parts)), None)


class SummaryUnits:
    """The SI unit of each number of one summary.json, as :data:`FIELDS` says where it is declared."""

    def __init__(self, summary: dict):
        self.summary = summary

    @staticmethod
    def rule(path: str) -> FieldUnit | None:
        """The first row of :data:`FIELDS` matching ``path``, None for a field the table does not know."""
        return _rule(path)

    def unit(self, path: str) -> str | None:
        """The SI unit of the number at ``path`` ("1" for a pure number), None where nothing declares it."""
        rule = self.rule(path)
        if rule is None:
            return None
        parts = path.split("/")
        if rule.unit is not None:
            unit = rule.unit
        elif rule.key is not None:
            unit = _key_units().get(rule.fill(parts))
        elif rule.named_by is not None:
            unit = rule.units.get(value_at(self.summary, rule.fill(parts)))
        else:
            unit = value_at(self.summary, rule.fill(parts))
        return unit if isinstance(unit, str) else None

    def field(self, path: str) -> str:
        """The field ``path`` is one value of: its list indices as ``*``, except those that choose its unit (a Limit's row)."""
        parts = path.split("/")
        rule = self.rule(path)
        keep = rule.segments_used(len(parts)) if rule else set()
        return "/".join("*" if p.isdigit() and i not in keep else p for i, p in enumerate(parts))

    def optional(self, path: str) -> str | None:
        """Why ``path`` may be missing (a part of :data:`OPTIONAL` above it is absent or empty), else None."""
        parts = path.split("/")
        for prefix, why in OPTIONAL.items():
            n = prefix.count("/") + 1
            if parts[:n] == prefix.split("/") and not value_at(self.summary, prefix):
                return why
        return None
