"""The tune job: the NLP design, its independent check and the same check on the closed form, as one typed study."""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

from .. import progress
from ..design.tuning import Tuner, TuneResult, TuneStatus, tuning_leads
from ..display import Display, limit_pair, told_apart
from ..model.channels import Controller
from ..model.loop_model import loop_model
from ..problem import Problem
from ..results import Limit, LimitList
from .analytic import analytic_study, units_map

__all__ = ["ControllerTuneResult", "TuneStudy", "channel_closed_forms", "tune_controller", "tune_study", "tuned_design", "violations"]


@dataclass(frozen=True)
class TuneStudy:
    """The tuned design next to the closed form; ``to_dict`` is the JSON of ``maglev-opt tune``."""

    problem: Problem
    analytic: dict  # the analytic job's dict (gains, plant, scenarios)
    result: ControllerTuneResult
    # Per channel, the closed form at the channel's plant and every limit of the channel on it (None in closed-form mode).
    channel_closed_forms: dict | None = None  # channel -> Gains
    channel_checks: dict | None = None  # channel -> list[Limit]

    @property
    def tuner(self) -> Tuner:
        """The lead channel's tuner (the module loop's for a decentralized controller)."""
        return self.result.tuners[self.result.controller.lead]

    @property
    def analytic_check(self) -> list[Limit] | None:
        """Every limit on the closed form, for a controller of one channel (the module loop); per channel otherwise."""
        if self.channel_checks is None or len(self.result.channels) != 1:
            return None
        return next(iter(self.channel_checks.values()))

    def to_dict(self) -> dict:
        out = dict(self.analytic)
        out.update(self.result.to_dict())
        out["analytic"] = self.analytic["gains"]
        out["mode"] = self.problem.mode
        out["closed_form_mode"] = self.tuner.closed_form
        out["units"] = dict(units_map(), constraints="the unit of each limit is its own 'unit' field (SI)", objective="SI of the objective")
        omega_ol = self.analytic["gains"]["omega_ol"]
        if len(self.result.channels) == 1:  # the module loop: its contract at the top level, as it is
            if self.analytic_check is not None:
                out["analytic_check"] = [c.to_dict() for c in self.analytic_check]
            if self.result.gains is not None:
                out["gains"] = self.result.results[0].gains.to_dict(omega_ol)
            return out
        for name, r in zip(self.result.controller.names, self.result.results):
            if r.gains is not None:
                out["channels"][name]["gains"] = r.gains.to_dict(omega_ol)
        if out["gains"] is not None:
            out["gains"] = out["channels"][out["gains_channel"]]["gains"]
        for name in self.channel_closed_forms or {}:  # each channel's closed form is in the result's own contract
            out["channels"][name]["analytic_check"] = [c.to_dict() for c in self.channel_checks[name]]
        return out


def channel_closed_forms(problem: Problem, controller: Controller) -> dict:
    """channel name -> Gains: the worksheet's closed form (the problem's spec) at each channel's own plant."""
    from ..design.analytic import closed_form_of

    spec, model = problem.spec, loop_model(problem)
    return {c.name: closed_form_of(model, spec.damping, spec.bandwidth, c.plant).gains for c in controller.channels}


def tuned_design(problem: Problem) -> ControllerTuneResult:
    """The problem's tuned design, as ``run``, ``tune``, ``certify``, ``vehicle`` and ``export`` all take it: one tuning
    per channel of :func:`~maglev_opt.vehicle.channel_set` (:func:`tune_controller`). Check ``.ok`` before using the
    gains: an unverified result is never a design."""
    return tune_controller(problem)


def tune_study(problem: Problem) -> TuneStudy:
    """Solve the problem's tuning NLPs once and check each channel's closed form against the same limits."""
    analytic = analytic_study(problem).to_dict()
    # The same independent check on the closed form at each channel's plant (the worksheet's rule there): which limits
    # the hand design breaks, run beside the channel's tuning. Closed-form mode poses the closed form itself.
    result = tune_controller(problem, check_closed_forms=not problem.tune.closed_form)
    if problem.tune.closed_form:
        return TuneStudy(problem, analytic, result)
    return TuneStudy(problem, analytic, result, channel_closed_forms(problem, result.controller), result.closed_form_checks)


def violations(result) -> str:
    """The limits a tuning violates, each with the model it fails at (the vehicle mode and its factor, when it is one).

    When vehicle modes lighter than the module's own loop are in one design's model set (pitch and yaw with the
    worksheet's inertia, a decentralized design), the text says so: they stretch the mass range that design must hold.
    A controller of several channels (modal) gives each mode its own design: no such note.
    """
    problem = getattr(result, "problem", None)
    show = Display(problem.display) if problem is not None else None
    light = {}
    shared = len(getattr(result, "channels", ())) <= 1  # one design over every model (a TuneResult, or one channel)
    for m in result.models if shared else ():
        if m.get("mode", "module loop") != "module loop" and m["mode_factor"] < 1.0:
            light[m["mode"]] = m["mode_factor"]
    masses = [m["mass_factor"] for m in result.models]
    parts = []
    for c in result.violated:
        model = result.models[c.model] if 0 <= c.model < len(result.models) else {}
        where = ""
        if model.get("mode", "module loop") != "module loop":
            where = (f" at the {model['mode']} mode (mass factor {model['mode_factor']:.3g}"
                     + (f", unstable at {model['unstable_frequency_hz']:.4g} Hz" if "unstable_frequency_hz" in model else "") + ")")
        elif model:
            where = f" at mass factor {model['mass_factor']:.3g}"
        if show is not None:
            value, bound = limit_pair(c.value, c.bound, c.unit, show)
        else:  # no problem to give display units: SI, told apart the same way
            unit = "" if c.unit in ("", "1") else f" {c.unit}"
            value, bound = (x + unit for x in told_apart(c.value, c.bound))
        parts.append(f"{c.name} = {value} (bound {bound}){where}")
    if parts and light:
        names = " and ".join(f"the {k} mode (mass factor {v:.3g})" for k, v in sorted(light.items(), key=lambda kv: kv[1]))
        parts.append(f"{names} {'is' if len(light) == 1 else 'are'} lighter than the module's own loop: the decentralized "
                     f"design must hold mass factors {min(masses):.3g} to {max(masses):.3g} at once")
    return "; ".join(parts)


#: Worst first: the status of a controller's tuning is the worst of its channels'.
_STATUS_ORDER = ("failed", "no_feasible_design_found", "iteration_limit", "not_verified", "optimal")


@dataclass(frozen=True)
class ControllerTuneResult:
    """One tuning per channel of the controller, each verified at its own models.

    Each channel's NLP is separable from the others: its loop, model set and limits involve only its own
    gains (the modal channels decouple exactly on the rigid body, :mod:`maglev_opt.vehicle._channels`; the
    decentralized controller is one channel). The only limits that couple channels, each module's gap and
    coil when a guideway step passes under the car, are checked on the full coupled vehicle (the vehicle
    stage), exactly.
    """

    controller: Controller  # the channels; gains only when every channel has them (see :attr:`design`)
    results: tuple[TuneResult, ...]
    problem: Problem | None = None
    closed_form_checks: dict | None = None  # channel -> list[Limit]: each channel's closed form by its own check
    built: dict = dataclasses.field(default_factory=dict, compare=False, repr=False)  # channel -> Tuner, when tuned here
    warm_from: dict = dataclasses.field(default_factory=dict)  # channel -> the alike channel whose optimum started its solve

    def __getstate__(self) -> dict:
        # The tuners (their NLPs) stay in the process that built them: a checkpoint or a worker gets the results only.
        state = {k: v for k, v in self.__dict__.items() if k != "tuners"}
        state["built"] = {}
        return state

    @property
    def channels(self) -> tuple:
        return self.controller.channels

    @functools.cached_property
    def tuners(self) -> tuple[Tuner, ...]:
        """Each channel's tuner: the one that solved, when it ran in this process, else built on first use."""
        return tuple(self.built.get(ch.name) or Tuner(self.problem, **ch.tuner_options) for ch in self.channels)

    @property
    def status(self) -> TuneStatus:
        return TuneStatus(min((r.status.value for r in self.results), key=_STATUS_ORDER.index))

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.results)

    @property
    def gains(self) -> list[list[float]] | None:
        """[Ka, Kv, Ki, Kf] of every channel, in channel order (None when a channel has none)."""
        if any(r.gains is None for r in self.results):
            return None
        return [list(r.gains.vector) for r in self.results]

    @property
    def design(self) -> Controller | None:
        """The tuned controller (None when a channel has no gains); check :attr:`ok` before trusting it."""
        return None if self.gains is None else self.controller.with_gains(self.gains, "tuned")

    @property
    def constraints(self) -> list[Limit]:
        """Every channel's limits, with ``channel`` set (several channels) and ``model`` indexing :attr:`models`: a list,
        with ``.to_dataframe(units="display")`` for a notebook (:class:`~maglev_opt.results.LimitList`)."""
        display = None if self.problem is None else self.problem.display
        if len(self.results) == 1:
            return LimitList(self.results[0].constraints, display=display, models=self.models)
        out, offset = [], 0
        for ch, r in zip(self.channels, self.results):
            out += [dataclasses.replace(c.with_key(c.key.replace(channel=ch.name)), model=c.model + offset) for c in r.constraints]
            offset += len(r.models)
        return LimitList(out, display=display, models=self.models)

    @property
    def violated(self) -> list[Limit]:
        return [c for c in self.constraints if not c.satisfied]

    @property
    def models(self) -> list[dict]:
        if len(self.results) == 1:
            return list(self.results[0].models)
        return [dict(m, channel=ch.name) for ch, r in zip(self.channels, self.results) for m in r.models]

    @property
    def messages(self) -> list[str]:
        if len(self.results) == 1:
            return list(self.results[0].messages)
        return [f"{ch.name}: {m}" for ch, r in zip(self.channels, self.results) for m in r.messages]

    @property
    def solver(self) -> dict:
        return self.results[self.controller.lead].solver

    def to_dict(self) -> dict:
        """The tune contract (status, gains, constraints, robustness, models, solver).

        A controller of one channel (decentralized) gives that channel's contract as it is. With several channels,
        every channel is under ``channels``; ``gains``, ``robustness``, ``objective`` and ``analytic`` at the top are
        the lead (heave) channel's (the loop the gust reaches: the one the worksheet designs); ``status`` is the worst
        channel's, ``constraints`` and ``models`` all channels'; ``solver.solve_time_s`` the sum.
        """
        if len(self.results) == 1:
            return self.results[0].to_dict()
        lead = self.controller.lead
        out = self.results[lead].to_dict()
        out.update(structure=self.controller.structure, status=self.status.value, gains_channel=self.channels[lead].name,
                   constraints=[c.to_dict() for c in self.constraints], models=self.models, messages=self.messages)
        out["solver"] = dict(out["solver"], solve_time_s=sum(r.solver.get("solve_time_s", 0.0) for r in self.results),
                             channels={ch.name: r.solver for ch, r in zip(self.channels, self.results)})
        out["channels"] = {ch.name: dict(r.to_dict(), channel=ch.to_dict()) for ch, r in zip(self.channels, self.results)}
        for name, lead in self.warm_from.items():
            out["channels"][name]["warm_started_from"] = lead
        if self.problem is not None:
            # Each channel's closed form at its own plant: what --design analytic is for this controller. (A channel's
            # tuner centres tune.gain_range on the module loop's closed form: that stays under gain_range_reference.)
            omega_ol = (out.get("analytic") or {}).get("omega_ol")
            for name, gains in channel_closed_forms(self.problem, self.controller).items():
                entry = out["channels"][name]
                entry["gain_range_reference"], entry["analytic"] = entry.get("analytic"), gains.to_dict(omega_ol)
        return out


def tune_controller(problem: Problem, *, check_closed_forms: bool = False) -> ControllerTuneResult:
    """Tune every channel of the problem's controller (:func:`~maglev_opt.vehicle.channel_set`), each against its model set.

    The channels' NLPs are separable, so they run on the cores (:func:`maglev_opt.parallel.fork_map`; each
    channel's multistart then runs in its worker, in order; one channel runs here, its multistart on the cores).
    Channels that pose the same problem up to rounding (the mirror-image frames of a vehicle: f1_heave and f4_heave)
    are tuned once with the multistart; each of the others then solves its own NLP warm from that optimum and is
    verified at its own models (``warm_started_from`` in its JSON). ``check_closed_forms``: also every limit of each
    channel on the closed form at that channel's plant, in the same worker.
    """
    from ..parallel import fork_map
    from ..vehicle import channel_set

    controller = channel_set(problem)
    closed = channel_closed_forms(problem, controller) if check_closed_forms else {}
    built: dict = {}  # filled only for channels tuned in this process (kept: building a tuner costs seconds)
    channels = controller.channels
    lead_of = tuning_leads(channels)

    def tune_channel(channel, warm=None):
        tuner = Tuner(problem, **channel.tuner_options)
        built[channel.name] = tuner
        say = functools.partial(bar.event, channel.name)
        result = tuner.solve(warm_start=warm, progress=say)
        warmed = warm is not None and result.ok
        if warm is not None and not result.ok:
            result = tuner.solve(progress=say)  # the warm start did not carry over: its own multistart, as every other channel
        bar.finished(channel.name, result.status.value)
        return result, (list(tuner.posing.check(closed[channel.name].vector).limits) if check_closed_forms else None), warmed

    # Every channel's solve needs scipy.optimize (SLSQP, NNLS, HiGHS; 0.2-0.3 s to import): once here, before the
    # channels fork, not in each worker.
    import scipy.optimize  # noqa: F401

    leads = sorted(set(lead_of))
    with progress.board(f"tune {problem.name}", len(channels), "channel") as bar:
        outcomes = dict(zip(leads, fork_map(tune_channel, [channels[i] for i in leads])))
        followers = [i for i in range(len(channels)) if lead_of[i] != i]
        # Only a verified optimum seeds a twin (a lead without one, e.g. from the feasibility phase, whose NLP has a
        # slack variable more, leaves its twins to their own multistart).
        warm = [outcomes[lead_of[i]][0].warm_start if outcomes[lead_of[i]][0].ok else None for i in followers]
        outcomes.update(zip(followers, fork_map(lambda job: tune_channel(*job), list(zip([channels[i] for i in followers], warm)))))
    outcomes = [outcomes[i] for i in range(len(channels))]
    checks = {ch.name: check for ch, (_, check, _) in zip(channels, outcomes)} if check_closed_forms else None
    warm_from = {channels[i].name: channels[lead_of[i]].name for i in followers if outcomes[i][2]}
    return ControllerTuneResult(controller, tuple(r for r, _, _ in outcomes), problem, checks, built, warm_from)
