"""From continuous gains to the digital controller: Tustin with pre-warping, and the one controller step in CasADi.

The continuous controller is Ic = Kf e + Kf Ki/s e with e formed from the measured gap, velocity and
acceleration; its only dynamic element is the integrator, so discretizing the design means
discretizing Ki/s. Tustin pre-warped at w0 maps s to (w0 / tan(w0 T/2)) (z - 1)/(z + 1): the
integrator's step becomes T' = 2 tan(w0 T/2) / w0 with a direct term T'/2, and its frequency
response is exact at w0 (the gain crossover of the continuous design). The proportional,
velocity and acceleration terms are static gains and carry over unchanged; what sampling costs is
therefore the hold, the computation delay and the anti-aliasing filter's phase, which the discrete
margins measure.

The other way to a discrete controller, gains tuned against the sampled loop itself, is
:func:`tune_against_sampled_loop`: the continuous tuner on a delay-shifted loop, its bounds tightened
until the exact sampled-loop check meets every limit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache

import casadi as ca

from ..model.sampled import COMMAND_NAMES, MEASUREMENT_NAMES, ControlLaw, ModalLaw, modal_step_terms
from .tuning import tightened_factor


def tustin_law(gains, period: float, prewarp: float | None, coil_limit: float = math.inf, anti_windup: bool = True) -> ControlLaw:
    """The continuous gains [Ka, Kv, Ki, Kf] with the integrator by Tustin, pre-warped at ``prewarp`` rad/s (None: plain Tustin)."""
    Ka, Kv, Ki, Kf = (float(g) for g in gains)
    if prewarp is not None and not 0 < prewarp * period < math.pi:
        raise ValueError(f"pre-warping frequency {prewarp} rad/s is not below the Nyquist frequency {math.pi / period} rad/s")
    step = period if prewarp is None else 2.0 * math.tan(prewarp * period / 2.0) / prewarp
    return ControlLaw(Ka, Kv, Ki, Kf, Ki * step, Ki * step / 2.0, coil_limit, anti_windup)


def euler_law(gains, period: float, coil_limit: float = math.inf, anti_windup: bool = True) -> ControlLaw:
    """Gains used as digital gains directly: the integrator x3+ = x3 + Ki T e (no direct term).

    The form the directly tuned discrete design takes: its Ki is chosen against the sampled loop itself.
    """
    Ka, Kv, Ki, Kf = (float(g) for g in gains)
    return ControlLaw(Ka, Kv, Ki, Kf, Ki * period, 0.0, coil_limit, anti_windup)


@cache
def _step_graph(anti_windup: bool, saturated: bool) -> ca.Function:
    """The controller step symbolic in its coefficients, in the operation order of :meth:`ControlLaw.step`."""
    state = ca.SX.sym("state", 1)
    y = ca.SX.sym("measurements", 3)
    c = ca.SX.sym("c", 6)  # Ka, Kv, Kf, increment, feedthrough, coil_limit
    Ka, Kv, Kf, inc, fb, limit = (c[i] for i in range(6))
    e = (y[0] - Kv * y[1]) - Ka * y[2]
    coil = Kf * e
    if saturated:
        coil = ca.fmin(ca.fmax(coil, -limit), limit)
    e_hat = coil / Kf if anti_windup else e
    sc = Kf * (state[0] + fb * e_hat)
    return ca.Function("step", [state, y, c], [state[0] + inc * e_hat, coil, sc])


def controller_step_function(law: ControlLaw, name: str = "maglev_step") -> ca.Function:
    """CasADi Function ``name(state, measurements)`` -> (state_next, coil_command, sc_command), coefficients embedded.

    state = [x3]; measurements = [gap, velocity, acceleration] (SI: m, m/s, m/s^2);
    coil_command and sc_command in ampere-turns. Saturation at +-coil_limit and the anti-windup are in the graph.
    """
    saturated = math.isfinite(law.coil_limit)
    graph = _step_graph(law.anti_windup, saturated)
    state = ca.SX.sym("state", 1)
    y = ca.SX.sym("measurements", 3)
    coefficients = ca.DM([law.Ka, law.Kv, law.Kf, law.increment, law.feedthrough, law.coil_limit if saturated else 0.0])
    state_next, coil, sc = graph(state, y, coefficients)
    return ca.Function(name, [state, y], [state_next, coil, sc], ["state", "measurements"], ["state_next", *COMMAND_NAMES])


def modal_step_function(law: ModalLaw, name: str = "maglev_step") -> ca.Function:
    """CasADi Function ``name(state, gap, velocity, acceleration)`` -> (state_next, coil_command, sc_command) of a modal law.

    state = the channels' integrators (n_channels); gap, velocity, acceleration = every module's sensor (n_modules
    each, SI); coil_command and sc_command = every module's ampere-turns. The measurement transform, the
    allocation, the per-module saturation and the channels' anti-windup are the graph of
    :func:`~maglev_opt.model.sampled.modal_step_terms`, the same operations as :meth:`ModalLaw.step`.
    """
    state = ca.SX.sym("state", law.n_channels)
    ys = [ca.SX.sym(n, law.n_modules) for n in MEASUREMENT_NAMES]
    terms = modal_step_terms(law, [state[j] for j in range(law.n_channels)], *([y[i] for i in range(law.n_modules)] for y in ys),
                             None, lambda v, lo, hi: ca.fmin(ca.fmax(v, lo), hi))
    return ca.Function(name, [state, *ys], [ca.vertcat(*t) for t in terms], ["state", *MEASUREMENT_NAMES], ["state_next", *COMMAND_NAMES])


def step_function(law: ControlLaw | ModalLaw, name: str = "maglev_step") -> ca.Function:
    """The C step's CasADi Function of either law."""
    return modal_step_function(law, name) if isinstance(law, ModalLaw) else controller_step_function(law, name)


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


def _tightened(scale: dict[str, float], missed: list[dict], posed: dict, backoff: float) -> dict[str, float]:
    """The NLP's bound factors (limit name -> factor in (0, 1], as ``Tuner.solve(bound_scale=...)`` takes them) after
    the sampled loop missed the rows ``missed``; ``posed`` holds the NLP's limits at the same gains, by name.

    The NLP holds its own figure n to f * bound (upper; lower: bound / f) and the sampled loop reads s where the NLP
    reads n: the NLP is optimistic by r = n / s (upper; lower: s / n), so f = (1 - backoff) r puts the sampled value
    (1 - backoff) inside the bound if r holds at the new gains. r is set afresh each time, never compounded; where
    it does not tighten (the ratio moved with the gains), f shrinks by the miss itself, so every miss tightens.
    Limits the sampled loop meets keep their factor: a bound is never loosened.
    """
    out = dict(scale)
    for row in missed:
        limit = posed.get(row["name"])
        sampled, bound = row["value"], row["bound"]
        if limit is None or not (math.isfinite(sampled) and sampled > 0):
            continue
        nlp = limit.nlp_value if limit.nlp_value is not None else limit.value
        if not (nlp is not None and math.isfinite(nlp) and nlp > 0):
            continue
        out[row["name"]] = tightened_factor(nlp, sampled, bound, row["sense"], out.get(row["name"], 1.0), backoff)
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
    scale: dict[str, float] = {}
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
        posed = {c.name: c for c in result.constraints}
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


def _nlp_bounds(scale: dict[str, float], rows: list[dict]) -> dict:
    """Each tightened limit's bound as the NLP holds it, in the limit's own unit, next to the limit and the factor."""
    out = {}
    for row in rows:
        factor = scale.get(row["name"])
        if factor is not None:
            held = row["bound"] * factor if row["sense"] == "upper" else row["bound"] / factor
            out[row["name"]] = {"factor": factor, "bound": row["bound"], "nlp_bound": held, "sense": row["sense"], "unit": row["unit"]}
    return out


__all__ = ["tustin_law", "euler_law", "controller_step_function", "modal_step_function", "step_function", "MEASUREMENT_NAMES",
           "SampledTuning", "tune_against_sampled_loop", "worst_sampled_margin"]
