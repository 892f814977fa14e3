"""The typed result of ``maglev-opt run``: one object per stage, gathered in :class:`RunResult`.

Each stage keeps the typed result of the job it ran (:class:`~maglev_opt.jobs.analytic.AnalyticStudy`,
:class:`~maglev_opt.design.tuning.TuneResult`, :class:`~maglev_opt.jobs.certify.CertificateStudy`,
:class:`~maglev_opt.jobs.vehicle.VehicleStudy`, the sweep's and the export's results) together with what the
run adds to it (the nominal evaluation of the tuned gains, the structure of a modal design, which design the
vehicle stage stands behind). :meth:`RunResult.to_dict` is the one rendering into summary.json; the report
and the CLI's text are drawn from this object (the report from that rendering, so that every number on the
page carries the path of its value in summary.json and can be checked against it).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import Any

from ..analysis.evaluate import DesignEvaluation
from ..analysis.responses import SCENARIO_UNITS
from ..analysis.robustness import ROBUSTNESS_UNITS
from ..errors import EXIT_INTERNAL
from ..model.loop_model import CORRECTIONS, VEHICLE_CORRECTIONS, WORKSHEET_SLIPS
from ..problem import Problem
from ..results import RATE, si
from .analytic import GAIN_UNITS, AnalyticStudy, units_map

#: Stages in the order they run; each later one uses what the earlier ones produced, when they produced it.
STAGES = ("analytic", "tune", "robustness", "certificate", "vehicle", "sweep", "export")
DESIGNS = ("analytic", "tuned")
#: A stage a signal stopped (nothing of it is kept), and a later stage of that run.
INTERRUPTED, NOT_RUN = "interrupted", "not run"

__all__ = ["DESIGNS", "INTERRUPTED", "NOT_RUN", "STAGES", "DesignCertificate", "DesignRobustness", "FigureRecord", "RunResult", "RunVerdict",
           "StageRecord", "TuneStage", "VehicleChoice", "summary_units", "worksheet_slips"]


def summary_units() -> dict:
    """Field -> SI unit for summary.json (vehicle and sweep results carry their own ``units`` maps)."""
    return {
        "problem": {"scenarios": {"gust": {"force": "N", "horizon": "s"}, "descent": {"drop": "m", "duration": "s", "horizon": "s"},
                                  "step": {"height": "m", "horizon": "s"}},
                    "limits": {"coil_ampere_turns": "A"}, "uncertainty": "factors and relative tolerances, 1"},
        "analytic": units_map(),
        "tune": {"gains": GAIN_UNITS, "objective": "SI of tune.objective",
                 "constraints": "value and bound in the SI unit of each limit (m, A, rad, s, 1)",
                 "robustness": ROBUSTNESS_UNITS, "models": "factors 1; peaks m and A; robustness as in tune.robustness",
                 "nominal": {"closed_loop_poles": "rad/s", "spectral_abscissa": RATE, "scenarios": SCENARIO_UNITS},
                 "solver": {"solve_time_s": "s", "build_time_s": "s", "wall_time_s": "s"}},
        "robustness": ROBUSTNESS_UNITS,
        "certificate": {"decay_rate": RATE, "spectral_abscissa": RATE, "lmi_decay_rate": RATE,
                        "hinf": {"gust_to_gap": "m/N", "guideway_to_coil": "A/m"}, "solver": {"time_s": "s"}},
        "vehicle": "each design's own map: vehicle.<design>.units",
        "sweep": "per column: sweep.units",
        "export": "its own map: export.units",
        "stages": {"seconds": "s"},
        "seconds": "s",
    }


#: Which verdicts a key's section feeds, for the report's list of assumed values (first match by prefix).
ASSUMED_VERDICTS = (
    (("plant.", "loop.", "spec.", "magnet."), "every verdict: the closed form and the tuned gains, both certificates, the vehicle stage and the export"),
    (("uncertainty.",), "the tuning's model set and the robust certificate over the uncertainty box"),
    (("scenarios.", "constraints.", "limits."), "which limits hold: the tuning's, the vehicle stage's and the export's"),
    (("vehicle.frames", "vehicle.magnets", "vehicle."), "the vehicle stage: the car's stability and certificate, its limits at every "
                                                        "magnet, the nonlinear car and ride quality; the export's car"),
    (("ride.",), "ride quality and the frame-body trade; the passing step's arrival times (ride.speed)"),
    (("controller.",), "the export: the sampled design and its limits"),
)


def magnet_description(problem: Problem) -> dict:
    """A normal-conducting magnet as the report shows it: its kind, its coil at the operating point (SI)."""
    from ..schema.magnet import normal_conducting_coil

    units = {"count": "1", "turns": "1", "resistance": "ohm", "inductance": "H", "nominal_gap": "m", "bias_current": "A",
             "bias_flux_density": "T", "voltage_limit": "V", "current_limit": "A", "saturation_flux_density": "T",
             "current_bandwidth": "rad/s", "bias_voltage": "V"}
    return {"kind": "normal_conducting", "count": problem.section("magnet").count,
            **normal_conducting_coil(problem.section("magnet"), problem.plant).to_dict(), "units": units}


def assumed_values(problem: Problem) -> list[dict]:
    """The problem's [[problem.assumed]] entries with the value the file gives (or the default it leaves) and the verdicts
    that rest on them. For a key of an array of tables (``vehicle.frames.mass``) the value is the entries' one value, or
    the list of their distinct values."""
    from ..problem import schema_reference

    defaults = {row["key"].replace("[]", ""): f"default: {row['default']} {row['unit']}" for row in schema_reference()}
    out = []
    for entry in problem.info.assumed:
        section, _, name = entry.key.rpartition(".")
        node = problem.document
        for part in section.split("."):
            node = node.get(part, {}) if isinstance(node, dict) else {}
        if isinstance(node, list):  # an array of tables: the values its entries give
            given = list(dict.fromkeys(str(item[name]) for item in node if isinstance(item, dict) and name in item))
            value = given[0] if len(given) == 1 else (given or defaults[entry.key])
        else:
            value = node.get(name, defaults[entry.key]) if isinstance(node, dict) else defaults[entry.key]
        verdicts = next(text for prefixes, text in ASSUMED_VERDICTS if entry.key.startswith(prefixes))
        out.append({"key": entry.key, "value": value, "why": entry.why, "verdicts": verdicts})
    return out


def assumptions_with_sensitivities(problem: Problem, study) -> tuple[list[dict], dict | None]:
    """Every [[problem.assumed]] entry (:func:`assumed_values`) with its measured ``sensitivities``, ranked by influence
    (largest first), and the study's own figures; entries keep the file's order, with ``sensitivities`` None, before
    the vehicle stage measured them."""
    entries = assumed_values(problem)
    if study is None:
        return [dict(e, sensitivities=None) for e in entries], None
    data = study.to_dict()
    measured = {e["key"]: e for e in data.pop("entries")}
    order = {key: i for i, key in enumerate(measured)}
    ranked = sorted(entries, key=lambda e: order.get(e["key"], len(order)))
    return [dict(e, sensitivities={k: v for k, v in measured[e["key"]].items() if k not in ("key", "why")}
                 if e["key"] in measured else None) for e in ranked], data


def car_description(problem: Problem) -> dict:
    """What the problem's car is, for every sentence that names it: its magnets, its frames, and whether it is the
    worksheet's car (its 12 canted modules on one body), on which alone the worksheet's slips bear."""
    from ..vehicle import N_MODULES

    veh = problem.section("vehicle")
    magnets, frames = len(veh.magnets) or N_MODULES, len(veh.frames)
    worksheet = not veh.magnets and not veh.frames
    if worksheet:
        text = f"the worksheet's {magnets}-module car"
    else:
        text = f"the {magnets}-magnet car" + (f" on {frames} levitation frame{'s' if frames != 1 else ''}" if frames else "")
    return {"magnets": magnets, "frames": frames, "worksheet_car": worksheet, "description": text,
            "magnet_word": "module" if worksheet else "magnet"}


def worksheet_slips(mode: str, inertia_given: bool = False) -> list[dict]:
    """The worksheet's slips and, per slip, the correction this run applies (physics mode) or none.

    Slip 6 (the vehicle's inertia) is corrected only when the problem leaves both inertias to the default.
    """
    corrections = {**CORRECTIONS, **({} if inertia_given else VEHICLE_CORRECTIONS)}
    return [{"slip": n, "worksheet": text, "corrected": mode == "physics" and n in corrections,
             "correction": corrections.get(n) if mode == "physics" else None}
            for n, text in WORKSHEET_SLIPS.items()]


def _dict(obj) -> Any:
    """A stage's typed result as JSON data (a stage that failed may have left a partial result, already data)."""
    return obj.to_dict() if hasattr(obj, "to_dict") else obj


@dataclass(frozen=True)
class StageRecord:
    """How one stage ended: ``ok``, ``skipped``, ``failed`` (a design failure or bad stage input), ``error`` (a crash),
    ``interrupted`` (a signal stopped it; exit code 128 + the signal) or ``not run`` (after an interrupted one; no exit code)."""

    status: str
    message: str
    exit_code: int | None
    seconds: float = si("s", 0.0)
    traceback: tuple | None = None

    def to_dict(self) -> dict:
        out = {"status": self.status, "message": self.message, "exit_code": self.exit_code, "seconds": self.seconds}
        if self.traceback is not None:
            out["traceback"] = list(self.traceback)
        return out


@dataclass(frozen=True)
class RunVerdict:
    """The run's status and exit code, decided here from its stage records and nowhere else."""

    status: str  # verified | design_failure | error | interrupted | running
    exit_code: int | None
    complete: bool

    @classmethod
    def of(cls, stages: dict[str, StageRecord]) -> RunVerdict:
        """Every stage ran: verified (0), else ``error`` (exit 4) if a stage crashed (a bug is never a design failure),
        else design_failure with the worst stage's exit code; a stage a signal stopped: interrupted with its code
        (130 SIGINT, 143 SIGTERM); otherwise (stages missing after a crash) interrupted, 1."""
        stopped = [s for s in stages.values() if s.status == INTERRUPTED]
        if stopped:
            return cls("interrupted", stopped[0].exit_code, False)
        complete = tuple(stages) == STAGES
        if not complete:
            return cls("interrupted", 1, False)
        if any(s.status == "error" for s in stages.values()):
            return cls("error", EXIT_INTERNAL, True)
        code = max((s.exit_code for s in stages.values()), default=0)
        return cls("verified" if code == 0 else "design_failure", code, True)


@dataclass(frozen=True)
class FigureRecord:
    """One figure of the run: its files (relative to the result directory) by format, the stage that drew it."""

    name: str
    stage: str
    caption: str
    files: dict  # format ("png", "svg") -> path relative to the result directory

    def to_dict(self) -> dict:
        return {"name": self.name, "stage": self.stage, "caption": self.caption, **self.files}


@dataclass(frozen=True)
class TuneStage:
    """The tune stage: the tuner's result and the nominal evaluation of its gains (per channel for a modal design)."""

    result: Any  # maglev_opt.jobs.tune.ControllerTuneResult
    closed_form_mode: bool
    omega_ol: float | None = si("rad/s", None)  # the open loop's natural frequency, for the gains' omega_z line
    nominal: dict = field(default_factory=dict)  # channel name -> DesignEvaluation

    @property
    def modal(self) -> bool:
        """Whether the design has several channels, each with its own entry under ``channels``."""
        return len(self.result.channels) > 1

    @property
    def lead_channel(self) -> str:
        """The channel the top-level gains stand for (the tune contract's ``gains_channel``)."""
        return self.result.controller.names[self.result.controller.lead]

    @property
    def lead_evaluation(self) -> DesignEvaluation | None:
        return self.nominal.get(self.lead_channel)

    @staticmethod
    def _nominal(ev: DesignEvaluation) -> dict:
        return {"closed_loop_poles": ev.poles_dict(), "spectral_abscissa": ev.system.spectral_abscissa, "scenarios": ev.metrics}

    def to_dict(self) -> dict:
        out = self.result.to_dict()
        out["closed_form_mode"] = self.closed_form_mode
        if not self.nominal:
            return out
        if self.modal:
            for ch, r in zip(self.result.channels, self.result.results):
                entry = out["channels"][ch.name]
                entry["gains"] = r.gains.to_dict(self.omega_ol)
                entry["nominal"] = self._nominal(self.nominal[ch.name])
            lead = out["channels"][self.lead_channel]
            out["gains"], out["nominal"] = lead["gains"], lead["nominal"]
        else:
            out["gains"] = self.result.results[0].gains.to_dict(self.omega_ol)
            out["nominal"] = self._nominal(self.nominal[self.lead_channel])
        return out


@dataclass(frozen=True)
class DesignRobustness:
    """Margins of one design: of its one loop, or of every channel's loop with the lead channel's at the top."""

    loops: dict  # label -> maglev_opt.analysis.robustness.LoopMargins
    lead: str  # the label whose margins stand for the design
    channel: str | None = None  # the lead channel's name (modal designs)

    @property
    def unstable(self) -> bool:
        return any(m.status == "unstable" for m in self.loops.values())

    def to_dict(self) -> dict:
        top = self.loops[self.lead].to_dict()
        if self.channel is None:
            return top
        return dict(top, channel=self.channel, channels={label: m.to_dict() for label, m in self.loops.items()})


@dataclass(frozen=True)
class DesignCertificate:
    """The certificate of one design: its loop's, or for a modal design every channel's loop (certified when all are)."""

    loops: dict  # label -> certificate result (maglev_opt.jobs.certify.CertificateStudy, or the decay-rate LMI alone)
    lead: str | None = None  # the one loop's label (decentralized); None for a modal design
    scope: str = "each channel's loop at its own plant, and robustly over the box there; the slowest channel's decay rate"

    @functools.cached_property
    def _data(self) -> dict:
        # The certificate jobs' results are final once the stage ends: rendered once, not at every summary write.
        return {label: _dict(c) for label, c in self.loops.items()}

    def _loop(self, label: str) -> dict:
        return self._data[label]

    @property
    def certified(self) -> bool:
        return all(self._loop(label).get("certified") for label in self.loops)

    @property
    def status(self) -> str:
        if self.certified:
            return "certified"
        return next(self._loop(label).get("status", "not certified") for label in self.loops if not self._loop(label).get("certified"))

    def to_dict(self) -> dict:
        if self.lead is not None:
            return self._loop(self.lead)
        certs = {label: self._loop(label) for label in self.loops}
        rates = [c.get("decay_rate") for c in certs.values()]
        ok = self.certified
        return {"certified": ok, "status": self.status, "decay_rate": min(rates) if ok else None, "channels": certs, "scope": self.scope}


@dataclass(frozen=True)
class VehicleChoice:
    """The design the vehicle stage stands behind, why, and how the designs it does not judge fare."""

    design: str
    reason: str
    not_chosen_failures: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return {"design": self.design, "reason": self.reason, "not_chosen_failures": list(self.not_chosen_failures)}


@dataclass
class RunResult:
    """Everything one run computed, stage by stage; filled as the stages run, rendered by :meth:`to_dict`.

    A stage field is None until its stage produced a result. A stage that failed on a
    :class:`~maglev_opt.errors.MaglevError` carrying a partial result keeps it in ``partial``.
    """

    problem: Problem
    stages: dict = field(default_factory=dict)  # name -> StageRecord, in the order they ran
    figures: list = field(default_factory=list)  # FigureRecord
    analytic: AnalyticStudy | None = None
    tune: TuneStage | None = None
    robustness: dict | None = None  # design -> DesignRobustness
    certificate: dict | None = None  # design -> DesignCertificate
    vehicle: dict | None = None  # design -> maglev_opt.jobs.vehicle.VehicleStudy
    vehicle_choice: VehicleChoice | None = None
    assumptions: Any = None  # maglev_opt.jobs.assumptions.SensitivityStudy of the chosen design (the vehicle stage's)
    sweep: Any = None  # maglev_opt.sweep.SweepResult
    sweep_scope: str | None = None
    export: Any = None  # maglev_opt.jobs.export.ExportResult
    partial: dict = field(default_factory=dict)  # stage -> the partial result its failure carried (data)
    verdict: RunVerdict = RunVerdict("running", None, False)
    seconds: float | None = si("s", None)

    @property
    def status(self) -> str:
        return self.verdict.status

    @property
    def exit_code(self) -> int | None:
        return self.verdict.exit_code

    def problem_dict(self) -> dict:
        """The problem as the report shows it (``assumed`` only when the problem declares assumed values)."""
        p = self.problem
        return {"name": p.name, "title": p.info.title, "source": p.source, "mode": p.mode, "digest": p.digest(),
                "display": dataclasses.asdict(p.display), "has_sweep": p.sweep is not None,
                "scenarios": dataclasses.asdict(p.scenarios), "limits": dataclasses.asdict(p.limits),
                "uncertainty": dataclasses.asdict(p.uncertainty), "car": car_description(p)} | (
                    {"assumed": assumed_values(p)} if p.info.assumed else {}) | (
                    # a normal-conducting magnet's coil and chopper at the operating point (the hybrid's is the default)
                    {"magnet": magnet_description(p)} if p.section("magnet").normal_conducting else {})

    def to_dict(self) -> dict:
        """summary.json: SI numbers with the ``units`` map; the keys of the run's JSON contract."""
        veh = self.problem.section("vehicle")
        out: dict = {"status": self.status, "exit_code": self.exit_code, "problem": self.problem_dict(), "units": summary_units(),
                     "stages": {name: st.to_dict() for name, st in self.stages.items()},
                     # The worksheet's slips bear on its own model: shown in worksheet mode or on the worksheet's car only.
                     "slips": (worksheet_slips(self.problem.mode, veh.pitch_inertia is not None and veh.yaw_inertia is not None)
                               if self.problem.mode == "worksheet" or car_description(self.problem)["worksheet_car"] else []),
                     "figures": [f.to_dict() for f in self.figures]}
        if self.analytic is not None:
            analytic = self.analytic.to_dict()
            analytic.pop("units")  # in the top-level units map
            out["analytic"] = analytic
        if self.tune is not None:
            out["tune"] = self.tune.to_dict()
        for name in ("robustness", "certificate", "vehicle"):
            per_design = getattr(self, name)
            if per_design is not None:
                out[name] = {design: _dict(r) for design, r in per_design.items()}
        if self.vehicle_choice is not None:
            out["vehicle_choice"] = self.vehicle_choice.to_dict()
        if self.problem.info.assumed:
            out["assumptions"], study = assumptions_with_sensitivities(self.problem, self.assumptions)
            if study is not None:
                out["assumption_study"] = study
        if self.sweep is not None:
            out["sweep"] = dict(self.sweep.to_dict(), **({"scope": self.sweep_scope} if self.sweep_scope else {}))
        if self.export is not None:
            out["export"] = self.export.to_dict()
        for name, data in self.partial.items():
            out.setdefault(name, data)
        if self.seconds is not None:
            out["seconds"] = self.seconds
        return out

