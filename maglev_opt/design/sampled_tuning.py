"""The tuner driven against the sampled-data loop: gains tuned for sampling instead of discretized after the fact.

The continuous tuner (:class:`~maglev_opt.design.tuning.Tuner`) poses its NLP on the loop model with the
hold and the computation delay added to its delay (:meth:`~maglev_opt.model.loop_model.LoopModel.with_sampling`),
one NLP per channel of the controller (their limits involve only their own gains); each channel's gains are
judged exactly on its sampled loop (:func:`~.digital_controller.digital_loop`, every model of its set), and where
they miss a limit the NLP's bound is tightened by the difference and the NLP re-solved
(:func:`tune_against_sampled_loop`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from ..model.loop_model import LoopModel, loop_model
from ..problem import Problem
from ..results import channel_row, row_key
from .digital_controller import digital_loop
from .tuning import Tuner, tightened_factor, tuning_leads

#: Re-solves of :func:`tune_against_sampled_loop` after the first solve, at most.
SAMPLED_TUNING_ITERATIONS = 6
#: Each tightening aims this far (relative) inside the bound on the sampled loop: the ratio of the sampled loop's
#: value to the NLP's moves a little with the gains, and aiming at the bound itself would miss about half the time.
SAMPLED_TUNING_BACKOFF = 5e-4


@dataclass
class SampledTuning:
    """The tuner driven against the sampled-data loop: the gains it ends with and every iteration that led there.

    ``limits`` are the sampled loop's (every model of the set, decided with no tolerance, rows as
    ``Limit.to_dict``) at ``gains``; ``iterations`` one entry per NLP solve, the first on the problem's own
    bounds. Nothing computed is dropped: when the cap is reached the gains with the smallest worst miss are
    kept, with their status saying so.
    """

    gains: list[float] | None
    tuner_status: str  # the NLP's status at the chosen iteration (TuneStatus value)
    limits: list[dict]
    iterations: list[dict] = field(default_factory=list)
    chosen_iteration: int | None = None
    stop_reason: str = ""

    @property
    def verified(self) -> bool:
        """Every limit satisfied on the sampled loop, exactly."""
        return self.gains is not None and bool(self.limits) and all(r["satisfied"] for r in self.limits)

    @property
    def status(self) -> str:
        """verified (every sampled limit met, the NLP converged and its own check passed); limits_met_not_optimal
        (every sampled limit met, but the NLP's solve is not an optimum); limits_not_met; failed (no gains)."""
        if self.gains is None:
            return "failed"
        if not self.verified:
            return "limits_not_met"
        return "verified" if self.tuner_status == "optimal" else "limits_met_not_optimal"

    @property
    def worst(self) -> tuple[str | None, float | None]:
        """(name, margin to bound) of the sampled limit nearest to or furthest past its bound."""
        return worst_sampled_margin(self.limits)

    def to_dict(self) -> dict:
        name, margin = self.worst
        return {"status": self.status, "verified": self.verified, "tuner_status": self.tuner_status, "gains": self.gains,
                "limits": self.limits, "iterations": self.iterations, "chosen_iteration": self.chosen_iteration,
                "stop_reason": self.stop_reason, "worst_limit": name, "worst_margin_to_bound": margin}


def worst_sampled_margin(limits: list[dict]) -> tuple[str | None, float | None]:
    """(name, margin_to_bound) of the worst row: relative distance inside the bound, negative past it. A violated
    row without a margin (a value that could not be computed, or a zero bound) counts as -inf."""
    worst_name, worst = None, math.inf
    for r in limits:
        margin = r.get("margin_to_bound")
        if margin is None:
            if r["satisfied"]:
                continue
            margin = -math.inf
        if margin < worst:
            worst_name, worst = r["name"], margin
    return worst_name, (None if worst_name is None else worst)


def _tightened(scale: dict, missed: list[dict], posed: dict, backoff: float) -> dict:
    """The NLP's bound factors (LimitKey -> factor in (0, 1], as ``Tuner.solve(bound_scale=...)`` takes them) after
    the sampled loop missed the rows ``missed``; ``posed`` holds the NLP's limits at the same gains, by key.

    The NLP holds its own figure n to f * bound (upper; lower: bound / f) and the sampled loop reads s where the NLP
    reads n: the NLP is optimistic by r = n / s (upper; lower: s / n), so f = (1 - backoff) r puts the sampled value
    (1 - backoff) inside the bound if r holds at the new gains. r is set afresh each time, never compounded; where
    it does not tighten (the ratio moved with the gains), f shrinks by the miss itself, so every miss tightens.
    Limits the sampled loop meets keep their factor: a bound is never loosened.
    """
    out = dict(scale)
    for row in missed:
        key = row_key(row)
        limit = posed.get(key)
        sampled, bound = row["value"], row["bound"]
        if limit is None or not (math.isfinite(sampled) and sampled > 0):
            continue
        nlp = limit.nlp_value if limit.nlp_value is not None else limit.value
        if not (nlp is not None and math.isfinite(nlp) and nlp > 0):
            continue
        out[key] = tightened_factor(nlp, sampled, bound, row["sense"], out.get(key, 1.0), backoff)
    return out


def tune_against_sampled_loop(tuner, first, sampled_limits: Callable[[list[float]], list[dict]], *,
                              iterations: int = SAMPLED_TUNING_ITERATIONS, backoff: float = SAMPLED_TUNING_BACKOFF) -> SampledTuning:
    """Tighten the NLP's bounds until its gains meet every limit on the sampled-data loop, or say they could not.

    ``tuner`` is the continuous tuner (``maglev_opt.design.tuning.Tuner``) of an approximation of the sampled loop
    (the hold and the computation delay as loop delay), ``first`` its result on the problem's own bounds, and
    ``sampled_limits(gains)`` the exact check on the sampled loop (every model of the set, rows as
    ``Limit.to_dict``). The verdict is always that check: after each solve every limit is evaluated there; when
    all are met the loop ends, else every missed limit the NLP poses has its bound tightened by how optimistic the
    NLP was about it at those gains (:func:`_tightened`) and the NLP is re-solved warm from its last point.
    A limit the NLP does not pose (the sampled loop's spectral radius) cannot be tightened directly; when only such
    limits miss, the loop stops and says so.
    """
    scale: dict = {}
    result, history, candidates = first, [], []
    stop = f"iteration cap reached ({iterations} re-solves)"
    for k in range(iterations + 1):
        gains = None if result.gains is None else [float(g) for g in result.gains.vector]
        rows = sampled_limits(gains) if gains is not None else []
        name, margin = worst_sampled_margin(rows)
        missed = [r for r in rows if not r["satisfied"]]
        history.append({
            "iteration": k, "tuner_status": result.status.value, "gains": gains,
            "nlp_bounds": _nlp_bounds(scale, rows),
            "worst_limit": name, "worst_margin_to_bound": margin, "missed": [r["name"] for r in missed], "limits": rows})
        if gains is None:
            stop = f"the NLP returned no gains ({result.status.value})"
            break
        candidates.append((k, gains, result.status.value, rows))
        if not missed:
            stop = "every limit met on the sampled loop"
            break
        posed = {c.key: c for c in result.constraints}
        new_scale = _tightened(scale, missed, posed, backoff)
        if new_scale == scale:
            stop = f"no limit the NLP poses can be tightened for {', '.join(r['name'] for r in missed)}"
            break
        if k == iterations:
            break
        scale = new_scale
        result = tuner.solve(warm_start=result.warm_start, bound_scale=scale)
    if not candidates:
        return SampledTuning(None, result.status.value, [], history, None, stop)
    # The first iteration that meets every limit ends the loop; otherwise the smallest worst miss.
    k, gains, status, rows = max(candidates, key=lambda c: _margin_key(c[3]))
    return SampledTuning(gains, status, rows, history, k, stop)


def _margin_key(rows: list[dict]) -> float:
    margin = worst_sampled_margin(rows)[1]
    return math.inf if margin is None else margin


def _nlp_bounds(scale: dict, rows: list[dict]) -> dict:
    """Each tightened limit's bound as the NLP holds it, in the limit's own unit, next to the limit and the factor (by
    the limit's name, for the JSON)."""
    out = {}
    for row in rows:
        factor = scale.get(row_key(row))
        if factor is not None:
            held = row["bound"] * factor if row["sense"] == "upper" else row["bound"] / factor
            out[row["name"]] = {"factor": factor, "bound": row["bound"], "nlp_bound": held, "sense": row["sense"], "unit": row["unit"]}
    return out




def sampling_model(problem: Problem, sample_rate_hz: float) -> LoopModel:
    """The problem's loop model with the hold and ``controller.computation_delay`` as loop delay, (c + 1/2) T."""
    ctrl = problem.section("controller")
    return loop_model(problem).with_sampling(1.0 / sample_rate_hz, ctrl.computation_delay, problem.loop.pade_order)


def tune_for_sampling(problem: Problem, controller, sample_rate_hz: float) -> list[SampledTuning] | None:
    """Every channel of ``controller`` (a :class:`~maglev_opt.vehicle.Controller`) tuned against its sampled loop at
    ``sample_rate_hz``, one :class:`SampledTuning` per channel; None in worksheet mode (its loop is ideal: it cannot
    carry the hold's delay).

    Each channel's NLP is its tuner's at the channel's own model set (a modal channel's mode; the module loop's box
    for the decentralized channel), on :func:`sampling_model`: the set the verdict, the channel's sampled loop at
    every model, is taken on. Not the vehicle modes a shared decentralized design holds in ``tune``: the tightening
    aims the NLP's bounds at the sampled check's figures, and with the modes' models in the NLP it did not meet them
    (tests/test_sampled_tuning.py's decentralized problem at 3 kHz: worst margin -0.061 after the cap); the coupled
    modes are judged on the car (:func:`~maglev_opt.jobs.export_car.car_study`), whose per-module limits are in the
    export's verdict. The first solves run on the cores (:func:`maglev_opt.parallel.fork_map`, as tune_controller runs
    them; alike channels warm from their lead's optimum, :func:`~maglev_opt.design.tuning.tuning_leads`); each channel
    is then tightened on its own, and a channel whose first solve meets every sampled limit is not re-solved.
    """
    from ..parallel import fork_map

    if problem.mode == "worksheet":
        return None
    model = sampling_model(problem, sample_rate_hz)
    channels = controller.channels
    lead_of = tuning_leads(channels)
    built: dict = {}  # filled only for channels tuned in this process (building a tuner costs seconds)

    def first(job):
        channel, warm = job
        tuner = Tuner(problem, model=model, channel=channel.mode)
        built[channel.name] = tuner
        result = tuner.solve(warm_start=warm)
        if warm is not None and not result.ok:
            result = tuner.solve()  # the alike channel's optimum did not carry over: its own multistart
        return result

    # Channels alike up to rounding (mirror-image frames) start warm from their lead's verified first optimum; each is
    # then tightened and judged on its own sampled loop.
    leads = sorted(set(lead_of))
    results = dict(zip(leads, fork_map(first, [(channels[i], None) for i in leads])))
    followers = [i for i in range(len(channels)) if lead_of[i] != i]
    seeds = [results[lead_of[i]].warm_start if results[lead_of[i]].ok else None for i in followers]
    results.update(zip(followers, fork_map(first, list(zip([channels[i] for i in followers], seeds)))))
    return [tune_against_sampled_loop(built.get(ch.name) or Tuner(problem, model=model, channel=ch.mode), results[i],
                                      lambda g, ch=ch: digital_loop(problem, g, sample_rate_hz, channel=ch).limits)
            for i, ch in enumerate(channels)]


#: Worst first: the status of a controller's tuning for sampling is its worst channel's.
_SAMPLED_STATUS_ORDER = ("failed", "limits_not_met", "limits_met_not_optimal", "verified")


def sampled_tuning_design(problem: Problem, tunings: list[SampledTuning], sample_rate_hz: float, names=None) -> tuple[dict | None, str]:
    """(the design tuned for sampling as the export's ``designs`` lists it, or None without gains; the note) of one
    channel's tuning, or of several channels' (``names``, one tuning each): gains and limits on the sampled loop, the
    status and every iteration."""
    delay = sampling_model(problem, sample_rate_hz).loop_parameters[2]
    labels = names or [None]
    statuses = [t.status for t in tunings]
    status = min(statuses, key=_SAMPLED_STATUS_ORDER.index)
    parts = []
    for label, t in zip(labels, tunings):
        worst_name, worst = t.worst
        where = "" if label is None else f"{label}: "
        figure = "" if worst is None else f", worst sampled margin {worst:+.3g} ({worst_name})"
        parts.append(f"{where}{t.status} after {len(t.iterations) - 1} re-solve(s){figure}")
    note = (f"tuned with loop.delay = {1e3 * delay:.6g} ms ({1e3 * (delay - problem.loop.delay):.6g} ms for hold and computation), "
            f"the NLP's bound tightened for each limit the sampled loop missed: {status} ({'; '.join(parts)})")
    if any(t.gains is None for t in tunings):
        return None, note
    entry = {"loop": f"sampled at {sample_rate_hz:g} Hz, Tustin pre-warped", "note": note, "status": status,
             "verified": all(t.verified for t in tunings)}
    if names is None:
        t = tunings[0]
        entry.update(gains=t.gains, limits=t.limits, tuner_status=t.tuner_status, iterations=t.iterations,
                     chosen_iteration=t.chosen_iteration, stop_reason=t.stop_reason)
    else:
        entry.update(gains=[t.gains for t in tunings], limits=[channel_row(r, n) for n, t in zip(names, tunings) for r in t.limits],
                     # "optimal" when every channel's NLP is, else the channels whose NLP is not, each with its status
                     tuner_status="; ".join(f"{n}: {t.tuner_status}" for n, t in zip(names, tunings) if t.tuner_status != "optimal") or "optimal",
                     iterations={n: t.iterations for n, t in zip(names, tunings)},
                     channels={n: {k: v for k, v in t.to_dict().items() if k not in ("limits", "iterations")} for n, t in zip(names, tunings)})
    return entry, note


__all__ = ["SAMPLED_TUNING_BACKOFF", "SAMPLED_TUNING_ITERATIONS", "SampledTuning", "sampled_tuning_design", "sampling_model",
           "tune_against_sampled_loop", "tune_for_sampling", "worst_sampled_margin"]
