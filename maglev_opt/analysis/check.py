"""The one pure check of a design: every limit of a problem at every model of a set, vectorized, no NLP, no state.

``check(loop, gains, models, spec)`` evaluates, for gains [Ka, Kv, Ki, Kf] on the loop model ``loop`` at every plant
model of ``models``, every limit of ``spec`` (:class:`~.limits.LimitSpec`) and returns a :class:`~.limits.LimitTable`.
The tuner, the sweep, certify, the vehicle's module limits and the export all call it; the tuner's rows
(:mod:`maglev_opt.design.rows`) read the same quantities with their derivatives.

Delay models, one per kind of figure:

- **time peaks** through an accurate delay model: a Pade approximant of order :data:`TIME_PADE_ORDER` in modal
  realization, the responses as sums of exponentials (:mod:`.modal`), every local peak refined by Newton's method
  on a scan no peak can hide in. Rows that are the delayed signal itself (the ramp rate, an ideal coil's current) are
  read before the delay and shifted by T, where the model is accurate (:func:`~maglev_opt.model.closed_loop.peak_shifted`).
  Each limit's value is verified twice at its worst model: against a matrix exponential (independent of the
  eigendecomposition) and against a Pade approximant of order :data:`REFERENCE_PADE_ORDER` (the delay model's own
  error); its stated accuracy (:data:`~.limits.ACCURACY`) is widened where either disagrees by more.
- **frequency figures** (Ms, phase, delay and gain margins) with the exact e^{-jwT} (:mod:`.frequency`);
- **stability**: the problem's own delay model stable, and with the exact delay by Nyquist (the delay-free loop
  stable and no crossover reaching -1 within the delay);
- **pole figures** (damping, decay rate) on the problem's own delay model (its Pade order), the model the
  certificates and the vehicle use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..linalg import expm_balanced
from ..model.closed_loop import LoopStructure, loop_matrices, peak_delayed, peak_shifted
from ..results import RATE, Limit
from .frequency import LoopGains, features, margins_table
from .limits import ACCURACY, TIME_KINDS, LimitSpec, LimitTable, time_kinds, worst_index
from .modal import ModalLoops, Peaks, ScenarioSet, refine_peaks, sampled_peaks, scan_grid, signals_at

__all__ = ["REFERENCE_PADE_ORDER", "TIME_PADE_ORDER", "Posing", "TimePeaks", "check", "loop_batch", "time_structure", "time_peaks"]

#: The delay model of the time peaks, and the higher order that measures its error at each check.
TIME_PADE_ORDER = 16
REFERENCE_PADE_ORDER = 28


def time_structure(loop, order: int = TIME_PADE_ORDER) -> LoopStructure:
    """The loop's structure with the accurate delay model of the time peaks (unchanged without a delay)."""
    s = loop.structure
    if not s.pade_order:
        return s
    return replace(s, pade_order=order, pade_sections=1, pade_realization="modal")


def delay_label(loop, order: int = TIME_PADE_ORDER) -> str:
    if loop.delay <= 0:
        return "no delay"
    if not any(peak_shifted(time_structure(loop, order))):  # a normal-conducting loop: every row where it is
        return (f"Pade-{order} (modal realization) of the {loop.delay:g} s delay; the voltage and the current rate carry "
                f"the delayed command beside the states, each peak checked against Pade-{REFERENCE_PADE_ORDER}")
    return (f"Pade-{order} (modal realization) of the {loop.delay:g} s delay; rows that are the delayed signal "
            f"itself read before it, T later")


def loop_batch(kind: str, structure: LoopStructure, gains, P: np.ndarray, loop_parameters):
    """(A, B, C, D), each (M, ., .), of one loop function (:func:`~maglev_opt.model.closed_loop.loop_matrices`) at the M
    plants of P (3, M)."""
    return loop_matrices(kind, structure, np.array(gains, dtype=float), np.asarray(P, dtype=float), loop_parameters)


class TimePeaks:
    """The peaks of every limited output in every scenario (and sign pattern) at every model of a loop.

    ``value[(scenario, kind)]`` and ``time[...]`` are (M,) arrays: the largest |y| over the scenario's sign patterns and
    its time (on the physical clock, a row read before the delay shifted by T); ``where[...]`` is the (instance,
    peak index) of each, for verification. Unstable models (or defective eigenvectors) are NaN.
    """

    def __init__(self, loops: ModalLoops, scenarios: ScenarioSet, instances: list[tuple[str, int]], shifts: np.ndarray,
                 peaks: Peaks, usable: np.ndarray, kinds: tuple[str, ...]):
        self.loops, self.scenarios, self.instances, self.shifts, self.peaks = loops, scenarios, instances, shifts, peaks
        self.kinds = kinds  # the time limits' kinds of the loop's peak outputs, in order
        M = loops.lam.shape[0]
        self.value, self.time, self.where = {}, {}, {}
        names = list(dict.fromkeys(base for base, _ in instances))
        size = np.abs(peaks.value)
        # Each (base scenario, output, model)'s largest peak over its sign patterns (the first of a tie).
        base_of = np.array([names.index(b) for b, _ in instances], dtype=int)
        K = len(kinds)
        group = (base_of[peaks.scenario] * K + peaks.output) * M + peaks.model
        order = np.lexsort((-size, group))
        first = order[np.concatenate([[True], group[order][1:] != group[order][:-1]])] if len(order) else order
        best = np.full(len(names) * K * M, -1)
        best[group[first]] = first
        best = np.where(np.tile(usable, len(names) * K), best, -1).reshape(len(names), K, M)
        for b, base in enumerate(names):
            for o, kind in enumerate(kinds):
                k = best[b, o]
                found = k >= 0
                value, time = np.full(M, np.nan), np.full(M, np.nan)
                value[found], time[found] = size[k[found]], peaks.tau[k[found]] + shifts[o]
                self.value[(base, kind)], self.time[(base, kind)] = value, time
                self.where[(base, kind)] = [int(i) if i >= 0 else None for i in k]


def time_peaks(loop, gains, P: np.ndarray, scenarios, *, order: int = TIME_PADE_ORDER, usable=None) -> TimePeaks:
    """Every limited output's peak (:class:`TimePeaks`) in every scenario of ``scenarios`` (base scenarios with their
    sign variants) at the M plants of P, through the Pade-``order`` delay model."""
    structure = time_structure(loop, order)
    A, B, C, D = loop_batch("peak", structure, gains, P, loop.loop_parameters)
    loops = ModalLoops.of(A, B, C, D)
    instances, parts = [], []
    for s in scenarios:
        for j, v in enumerate((s, *s.variants)):
            instances.append((s.name, j))
            parts.append(v)
    S = ScenarioSet.of(parts)
    shifts = np.array([loop.delay if shifted else 0.0 for shifted in peak_shifted(structure)])
    ok = (loops.spectral_abscissa < 0) & ~loops.defective
    if usable is not None:
        ok &= usable
    outputs = list(range(len(structure.peak_outputs)))
    peaks = Peaks.empty()
    if ok.any():
        good = np.flatnonzero(ok)
        sub = ModalLoops(*(getattr(loops, f)[good] for f in ("lam", "W", "Winv", "chat", "bhat", "D", "cond")))
        end = float(S.horizons.max())
        tau = scan_grid(sub, S, outputs, end)
        sampled, lo, hi = sampled_peaks(sub, S, outputs, tau, S.horizons[:, None] - shifts[None, :], relative=0.98, keep=3)
        found = refine_peaks(sub, S, sampled, lo, hi)
        peaks = Peaks(good[found.model], found.output, found.scenario, found.tau, found.value, found.edge)
    return TimePeaks(loops, S, instances, shifts, peaks, ok, time_kinds(structure))


def _expm_value(A, B, C, D, S: ScenarioSet, s: int, o: int, tau: float) -> float:
    """y_o(tau) of scenario s by matrix exponentials of the augmented [[A, B, 0], [0, 0, I], [0, 0, 0]] (one per step
    and ramp term): the independent value of a peak found on the sums of exponentials."""
    n, m = B.shape
    Maug = np.zeros((n + 2 * m, n + 2 * m))
    Maug[:n, :n], Maug[:n, n:n + m], Maug[n:n + m, n + m:] = A, B, np.eye(m)
    x = np.zeros(n)
    for t0, J, R in zip(S.times[s], S.jumps[s], S.slopes[s]):
        if tau < t0 or not (np.any(J) or np.any(R)):
            continue
        x += (expm_balanced(Maug * (tau - t0)) @ np.concatenate([np.zeros(n), J, R]))[:n]
    u = S.value(np.array([s]), np.array([tau]))[0]
    return float(C[o] @ x + D[o] @ u)


def _worst_robustness(per_model: list[dict]) -> dict:
    """Worst figure over the models, each with its companion frequency from the same model."""
    if not per_model:
        return {}
    out = {}
    for key, pick, companion in (("Ms", max, "Ms_frequency"), ("gain_margin_lower", max, None), ("gain_margin_upper", min, None),
                                 ("phase_margin", min, "crossover_frequency"), ("delay_margin", min, None)):
        chosen = pick(per_model, key=lambda r: r[key])
        out[key] = chosen[key]
        if companion is not None:
            out[companion] = chosen[companion]
    out["phase_margin_deg"] = math.degrees(out["phase_margin"])
    out["delay"] = per_model[0].get("delay", 0.0)
    return out


def _ise(A, B, C, size: float) -> float:
    """Exact integral of the squared gap error after a gust step, by a Lyapunov equation (integral action: e -> 0)."""
    import scipy.linalg

    b, c = B[:, 0] * size, C[0]
    x_ss = -np.linalg.solve(A, b)
    # Balanced first: the Pade cascade's loop matrix spans ~15 decades (|A| ~ 5e15 on the worksheet), where
    # Bartels-Stewart perturbs it into a wrong, even negative, integral (tests/test_tuning.py checks a quadrature).
    Ab, (sc, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    W = scipy.linalg.solve_continuous_lyapunov(Ab.T, -np.outer(c * sc, c * sc))
    return float((x_ss / sc) @ W @ (x_ss / sc))


def check(loop, gains, models, spec: LimitSpec, *, plant=None) -> LimitTable:
    """Every limit of ``spec`` for ``gains`` on ``loop`` (a :class:`~maglev_opt.model.loop_model.LoopModel`) at every model
    of ``models`` (a :class:`~maglev_opt.model.uncertainty.ModelSet` of the nominal ``plant``, default the loop's),
    strictly: satisfied means value <= bound (upper) or >= bound (lower) with the value's stated tolerance to spare.

    Returns
    -------
    LimitTable
        One limit per item of ``spec`` (worst over the models), the per-model values and entries, the worst
        robustness figures and the objective.
    """
    gains = tuple(float(g) for g in (gains.vector if hasattr(gains, "vector") else gains))
    plant = plant or loop.plant
    P = models.parameters(plant)
    M = P.shape[1]
    # Stability: the problem's own delay model, and (with a delay) the delay-free loop for the Nyquist premise.
    A_own = loop_batch("closed", loop.structure, gains, P, loop.loop_parameters)[0]
    poles = np.linalg.eigvals(A_own)
    own_abscissa = poles.real.max(axis=1)
    stable = own_abscissa < 0
    rob: list[dict | None] = [None] * M
    free = loop.without_delay
    if not spec.closed_form:
        A_free = loop_batch("closed", free.structure, gains, P, free.loop_parameters)[0]
        free_ok = np.linalg.eigvals(A_free).real.max(axis=1) < 0
        AL, BL, CL, DL = loop_batch("loop_gain", free.structure, gains, P, free.loop_parameters)
        good = np.flatnonzero(stable & free_ok)
        if len(good):
            lg = LoopGains.of(AL[good], BL[good][:, :, 2], -CL[good][:, 0, :], -DL[good][:, 0, 2], loop.delay)
            for i, r in zip(good, margins_table(features(lg), len(good))):
                rob[i] = r
        exact = np.array([r is not None and (r["stable_with_delay"] is not False) for r in rob])
        stable = stable & free_ok & exact
    time = time_peaks(loop, gains, P, spec.scenarios, usable=stable) if not spec.closed_form else None
    damping = np.array([min((-p.real / abs(p) for p in row if abs(p) > 0), default=1.0) for row in poles])

    entries = []
    for i, pm in enumerate(models):
        fm, fk, fi = pm.factors
        entry = {"mode": pm.mode, "mode_factor": pm.mode_factor, "mass_factor": fm, "stiffness_factor": fk,
                 "current_gain_factor": fi, "spectral_abscissa": float(own_abscissa[i])}
        if own_abscissa[i] >= 0:
            worst = poles[i][int(np.argmax(poles[i].real))]
            entry["unstable_frequency_hz"] = abs(worst.imag) / (2 * math.pi)
        elif not stable[i]:
            entry["exact_delay_stable"] = False
        if stable[i]:
            entry.update(decay_rate=float(-own_abscissa[i]), min_damping=float(damping[i]))
            if rob[i] is not None:
                entry["robustness"] = dict(rob[i], phase_margin_deg=math.degrees(rob[i]["phase_margin"]))
            if time is not None:
                entry["time_response_delay_model"] = delay_label(loop)
                for s in spec.scenario_names:
                    for kind in time.kinds:
                        entry[f"peak_{kind}_{s}"] = float(time.value[(s, kind)][i])
        entries.append(entry)

    limits, values, to_verify = [], {}, []
    frequency_value = {"Ms": "Ms", "phase_margin": "phase_margin", "delay_margin": "delay_margin",
                       "gain_margin_upper": "gain_margin_upper", "gain_margin_lower": "gain_margin_lower"}
    for item in spec.items:
        kind, key = item.key.kind, item.key
        tolerance, t_at = 0.0, None
        if kind == "stability":
            # The spectral abscissa of the problem's model; a model stable there but not with the exact delay fails too.
            i = int(np.argmax(np.where(stable, own_abscissa, np.inf)) if not stable.all() else np.argmax(own_abscissa))
            limit = Limit.check(key, float(own_abscissa[i]), 0.0, "upper", RATE, strict=True, active=False, model=i)
            if not stable.all():
                limit = replace(limit, satisfied=False)
            limits.append(replace(limit, delay_model=("exact e^{-sT} (Nyquist) and the Pade model's poles" if loop.delay > 0
                                                      else "no delay")))
            values[key] = own_abscissa.copy()
            continue
        if kind in TIME_KINDS:
            carried = models.carrying(key.scenario)
            v = np.where(carried & stable, time.value[(key.scenario, kind)], np.nan)
            accurate = time_structure(loop)
            delayed = peak_delayed(accurate)[time_kinds(accurate).index(kind)]
            tolerance = ACCURACY["delayed" if delayed else "smooth"] if loop.delay > 0 else ACCURACY["smooth"]
            delay_model = delay_label(loop)
        elif kind in frequency_value:
            v = np.array([r[frequency_value[kind]] if r is not None and stable[i] else np.nan for i, r in enumerate(rob)])
            tolerance, delay_model = ACCURACY["frequency"], ("exact e^{-sT}" if loop.delay > 0 else "no delay")
        elif kind == "damping":
            v = np.where(stable, damping, np.nan)
            tolerance, delay_model = ACCURACY["poles"], "Pade model's poles" if loop.delay > 0 else "no delay"
        elif kind == "decay_rate":
            v = np.where(stable, -own_abscissa, np.nan)
            tolerance, delay_model = ACCURACY["poles"], "Pade model's poles" if loop.delay > 0 else "no delay"
        else:
            raise ValueError(f"the check has no rule for a limit of kind {kind!r}")
        values[key] = v
        considered = v if kind not in TIME_KINDS else np.where(models.carrying(key.scenario), v, np.nan)
        pool = np.flatnonzero(models.carrying(key.scenario)) if kind in TIME_KINDS else np.arange(M)
        # Worst over the models that carry it and whose figure exists (an unstable model is the stability row's).
        live = [j for j in pool if stable[j]]
        if not live:
            i, value = int(pool[0]) if len(pool) else 0, math.nan
        else:
            sub = considered[live]
            i = live[worst_index(sub, item.sense)]
            value = float(considered[i])
        if kind in TIME_KINDS and math.isfinite(value):
            t_at = float(time.time[(key.scenario, kind)][i])
            to_verify.append((len(limits), key.scenario, kind, i))
        limits.append(Limit.check(key, value, item.bound, item.sense, item.unit, model=i, time=t_at,
                                  active=abs(value - item.bound) <= spec.verify_tolerance * abs(item.bound) if math.isfinite(value) else False,
                                  value_tolerance=tolerance))
        limits[-1] = replace(limits[-1], delay_model=delay_model)
    if to_verify:
        spreads = _verify_time_peaks(loop, gains, P, time, [(sc, kind, i) for _, sc, kind, i in to_verify])
        for (j, *_), spread in zip(to_verify, spreads):
            c = limits[j]
            if spread > c.value_tolerance:
                limits[j] = replace(Limit.check(c.key, c.value, c.bound, c.sense, c.unit, model=c.model, time=c.time, active=c.active,
                                                value_tolerance=spread), delay_model=c.delay_model)
        # A late peak may sit on a plateau (the descent's steady error): say from when it is reached.
        late = [(j, sc, kind, i) for j, sc, kind, i in to_verify
                if limits[j].time > PLATEAU_LATE * float(time.scenarios.horizons[time.peaks.scenario[time.where[(sc, kind)][i]]])]
        for (j, *_), reached in zip(late, first_reached(time, [(sc, kind, i) for _, sc, kind, i in late]) if late else []):
            if reached < (1.0 - PLATEAU_EARLIER) * limits[j].time:
                limits[j] = replace(limits[j], plateau_from=reached)
    robustness = _worst_robustness([r for r, ok in zip(rob, stable) if r is not None and ok])
    objective = _objective(spec, models, stable, time, loop, gains, P)
    return LimitTable(tuple(limits), values, tuple(entries), robustness, objective, gains)


def _objective(spec: LimitSpec, models, stable, time, loop, gains, P) -> float | None:
    """The objective from the check: the worst model's peak (peak objectives), the nominal ISE, the smallest decay rate."""
    if not spec.objective or not stable.all():
        return None
    pick = spec.objective_scenario()
    if pick is not None:
        s, kind = pick
        values = time.value[(s, kind)][models.carrying(s)]
        return float(np.max(values)) if np.all(np.isfinite(values)) else None
    if spec.objective == "max_decay_rate":
        A = loop_batch("closed", loop.structure, gains, P, loop.loop_parameters)[0]
        return float(-np.linalg.eigvals(A).real.max())
    if spec.objective == "ise_gust":
        A, B, C, _ = loop_batch("peak", time_structure(loop), gains, P[:, :1], loop.loop_parameters)
        gust = next(s for s in spec.scenarios if s.name == "gust")
        return _ise(A[0], B[0], C[0], float(gust.values[0][0]))
    return None


#: A peak reached on a plateau (a ramp's steady error under integral action is flat for seconds while rounding picks
#: the instant of its maximum): the first time the output comes within PLATEAU (relative) of its peak, on a uniform grid
#: of PLATEAU_SAMPLES over the scenario's horizon.
PLATEAU = 1e-3
PLATEAU_SAMPLES = 4001
#: Only a peak later than this share of its horizon is looked at (a plateau ends at the horizon or a breakpoint; an early
#: peak has none worth the 4,000 samples), and its plateau is reported when it starts this much (relative) earlier.
PLATEAU_LATE, PLATEAU_EARLIER = 0.2, 0.1


def first_reached(time: TimePeaks, wanted: list[tuple[str, str, int]]) -> list[float]:
    """For each time peak (scenario, kind, model), the first time (physical clock) its output is within PLATEAU of the
    peak: the peak's own time where it stands alone, the start of the plateau where the output is flat at its peak."""
    ks = [time.where[(s, kind)][m] for s, kind, m in wanted]
    pk = time.peaks.take(np.array(ks))
    out = []
    for j in range(len(ks)):
        end = float(time.scenarios.horizons[pk.scenario[j]] - time.shifts[pk.output[j]])
        tau = np.linspace(0.0, end, PLATEAU_SAMPLES)
        n = len(tau)
        y = signals_at(time.loops, time.scenarios, np.full(n, int(pk.model[j])), np.full(n, int(pk.output[j])),
                       np.full(n, int(pk.scenario[j])), tau)[0]
        near = np.flatnonzero(np.abs(y) >= abs(float(pk.value[j])) * (1.0 - PLATEAU))
        first = min(float(tau[near[0]]), float(pk.tau[j])) if near.size else float(pk.tau[j])
        out.append(first + float(time.shifts[pk.output[j]]))
    return out


def _verify_time_peaks(loop, gains, P, time: TimePeaks, wanted: list[tuple[str, str, int]]) -> list[float]:
    """The relative tolerance each time peak (scenario, kind, model) is known to: its sum of exponentials against a
    matrix exponential at the same instant (the eigendecomposition's rounding), and its delay model against
    Pade-REFERENCE_PADE_ORDER at the peak that model has nearby (the delay model's own error). Twice the larger
    disagreement: a bound, not an estimate."""
    ks = [time.where[(s, kind)][m] for s, kind, m in wanted]
    pk = time.peaks.take(np.array(ks))
    models = sorted(set(int(m) for m in pk.model))
    column = {m: j for j, m in enumerate(models)}
    sub = P[:, models]
    A, B, C, D = loop_batch("peak", time_structure(loop), gains, sub, loop.loop_parameters)
    value = np.abs(pk.value)
    spread = np.zeros(len(ks))
    for j in range(len(ks)):
        c = column[int(pk.model[j])]
        direct = abs(_expm_value(A[c], B[c], C[c], D[c], time.scenarios, int(pk.scenario[j]), int(pk.output[j]), float(pk.tau[j])))
        spread[j] = abs(direct - value[j]) / max(value[j], 1e-300)
    if loop.delay > 0:
        loops = ModalLoops.of(*loop_batch("peak", time_structure(loop, REFERENCE_PADE_ORDER), gains, sub, loop.loop_parameters))
        local = np.array([column[int(m)] for m in pk.model])
        t = pk.tau
        width = np.maximum(0.05 * t, 1e-5)
        end = time.scenarios.horizons[pk.scenario] - time.shifts[pk.output]
        start = Peaks(local, pk.output, pk.scenario, t, pk.value, pk.edge)
        found = refine_peaks(loops, time.scenarios, start, np.maximum(t - width, 0.0), np.minimum(t + width, end))
        usable = (loops.spectral_abscissa < 0) & ~loops.defective
        ref = np.where(usable[local], np.abs(np.abs(found.value) - value) / np.maximum(value, 1e-300), np.inf)
        spread = np.maximum(spread, ref)
    return list(2.0 * spread)


@dataclass(frozen=True)
class Posing:
    """What one channel's tuning poses and its check judges: the loop model, the plant models, the limits.

    Built once from a problem (:meth:`of`); the tuner solves on it and every other consumer (the tune job's check of
    the closed form, the sweep, the export's continuous check, the vehicle's module limits) checks on it, so a
    design is judged on the same models and limits wherever it is judged.
    """

    loop: object  # maglev_opt.model.loop_model.LoopModel
    models: object  # maglev_opt.model.uncertainty.ModelSet
    spec: LimitSpec
    closed_form: bool

    @classmethod
    def of(cls, problem, *, channel=None, vehicle_modes=(), model=None, closed_form: bool | None = None) -> Posing:
        """The posing of ``problem`` for a modal ``channel`` (a :class:`~maglev_opt.model.channels.TuningMode`; None for
        the module loop, whose shared design must also hold ``vehicle_modes``), on ``model`` (default the problem's loop
        model; the export's loop with the sampling delay), in closed-form mode (the worksheet's spec on the ideal loop,
        nominal plant, stability only) when the problem's tune.closed_form says so or ``closed_form`` asks."""
        from ..model.loop_model import loop_model
        from ..model.uncertainty import ModelSet, UncertaintyBox

        closed = problem.section("tune").closed_form if closed_form is None else closed_form
        base = loop_model(problem) if model is None else model
        loop = base.ideal if closed else base
        box = UncertaintyBox.from_uncertainty(problem.section("uncertainty"), coil_lag=loop.structure.coil_lag)
        models = ModelSet.of(box, channel=None if closed else channel, vehicle_modes=() if closed else tuple(vehicle_modes),
                             nominal_only=closed)
        return cls(loop, models, LimitSpec.of(problem, closed_form=closed), closed)

    def check(self, gains, plant=None) -> LimitTable:
        """:func:`check` of ``gains`` on this posing (at ``plant``, default the loop's)."""
        return check(self.loop, gains, self.models, self.spec, plant=plant)
