"""The tuning NLP: gains against gap, force and robustness limits over several plant models, on peaks, not samples.

Formulation (the measurements behind each choice: shared numerics notes, "Peaks instead of samples"):
- the variables are log factors on the closed form at the plant (:class:`~.rows.Parametrization`), so every
  variable is O(1) whatever the mass and gap; a peak objective adds its epigraph t;
- the rows (:mod:`.rows`) are one per local peak of every limited response near its bound, per feature of the loop
  gain with the exact delay (peaks of |S|, crossovers), and per rightmost eigenvalue, each with its exact gradient.
  They read the quantities the pure check reads, through the same delay models, held to the check's bound less its
  stated accuracy: the NLP's optimum is the check's, with no back-off and no tightening loop;
- each solve is SLSQP (an active-set SQP: the optimum of these problems is a vertex of active limits, where it lands
  exactly) on a fixed row set; the rows are rescanned at its solution, and any peak it did not carry that breaks its
  bound starts another round from there;
- the multistart screens many designs in one batched evaluation (:func:`~.rows.screen_designs`), solves the best
  distinct ones on a coarse delay model, and polishes only the distinct optima on the accurate one;
- no start reaching a feasible design starts the feasibility phase: the least largest normalized violation (a
  min-max over the whole gain box) from many screened stable starts. Only when it fails from every start is the
  verdict ``no_feasible_design_found``, with the least violation found;
- every candidate is judged by the pure check (:func:`maglev_opt.analysis.check.check`); the KKT residuals at the
  point decide whether a converged solve is an optimum.

Closed-form mode (tune.closed_form) poses the worksheet's spec as equations in CasADi (IPOPT): its only solution
is the closed form, which CI checks.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import Enum

import casadi as ca
import numpy as np

from ..analysis.check import TIME_PADE_ORDER, Posing, check
from ..analysis.limits import max_violation, normalized_violation
from ..display import Display, limit_value
from ..errors import DesignFailure, ProblemError
from ..interrupts import uncaught_by_solvers
from ..model.closed_loop import closed_loop_function
from ..model.magnet import OperatingPoint
from ..parallel import fork_map, usable_cores
from ..results import Limit, LimitKey
from .analytic import Gains, closed_form_of
from .optimality import KKT_TOLERANCE, KKTResiduals, kkt_residuals
from .polynomials import characteristic_coefficients, routh_first_column
from .rows import Parametrization, Rows, screen_designs
from .sqp import solve_many

__all__ = ["TuneResult", "TuneStatus", "Tuner", "max_violation", "tightened_factor", "tune", "tuning_leads"]


class TuneStatus(str, Enum):
    """What a tuning found. Only OPTIMAL has a design to use.

    OPTIMAL: a solve converged to a point whose KKT residuals are within tolerance, every limit holds at every model
    in the strict check, and it is the best of the multistart's verified points. NO_FEASIBLE_DESIGN_FOUND: the
    feasibility phase (a min-max over the whole gain box from many starts) found no point that meets every limit; a
    verdict of a global search, never a proof (the result carries the least violation found). There is no
    "infeasible": the tuner proves no infeasibility. NOT_VERIFIED: a solve converged but the check found a limit past
    its bound or the KKT residuals are too large.
    """

    OPTIMAL = "optimal"
    NO_FEASIBLE_DESIGN_FOUND = "no_feasible_design_found"
    FAILED = "failed"
    ITERATION_LIMIT = "iteration_limit"
    NOT_VERIFIED = "not_verified"


@dataclass(frozen=True)
class TuneResult:
    status: TuneStatus
    gains: Gains | None
    objective: float | None
    constraints: list
    robustness: dict
    solver: dict
    analytic: dict
    models: list
    warm_start: dict | None = field(default=None, repr=False)
    messages: tuple = ()
    objective_name: str = ""  # tune.objective; the objective's value is from the check, in SI

    @property
    def ok(self) -> bool:
        return self.status is TuneStatus.OPTIMAL

    @property
    def violated(self) -> list:
        return [c for c in self.constraints if not c.satisfied]

    def to_dict(self) -> dict:
        return {
            "status": self.status.value,
            "objective": self.objective,
            "objective_name": self.objective_name,
            "gains": self.gains.to_dict() if self.gains else None,
            "constraints": [c.to_dict() for c in self.constraints],
            "robustness": self.robustness,
            "analytic": self.analytic,
            "solver": self.solver,
            "models": self.models,
            "messages": list(self.messages),
        }


def tightened_factor(nlp: float, value: float, bound: float, sense: str, current: float, backoff: float, power: int = 1) -> float:
    """The factor on a limit's bound, as an NLP holds it, after a check of another model read ``value`` where the NLP
    read ``nlp`` (the sampled-data tuning's rule: the NLP there poses a continuous stand-in of the sampled loop).

    The NLP holds n <= f * bound (an upper limit; a lower one n >= bound / f). It under-read the check by
    r = n / v (lower: v / n), so f = (1 - b) r lands the check (1 - b) inside the bound if r holds at the new
    gains, b the back-off. Where it did not under-read, f shrinks by (1 - b) bound / v instead, so every miss
    tightens; f never rises above ``current``. ``power`` is 2 for figures held as squares.
    """
    ratio = (nlp / value) if sense == "upper" else (value / nlp)
    over = (bound / value) if sense == "upper" else (value / bound)
    return min(current, (1 - backoff) * ratio**power, current * (1 - backoff) * over**power)


#: The multistart's screen: the closed form's neighbourhood (3 x 3 x 3 around it) and this many Halton points over
#: the gain box; the feasibility phase screens more, over the whole box, and starts its min-max from the
#: FEASIBILITY_STARTS least-violating stable points of that screen at least 0.2 apart (measured on
#: problems/sweep.toml's grid: 10 of 12 such starts end at the same least violation), and polishes at most
#: FEASIBILITY_POLISHED of its distinct levels on the accurate delay model.
SCREENED = 64
FEASIBILITY_SCREENED = 128
FEASIBILITY_STARTS = 8
FEASIBILITY_POLISHED = 3
#: The screen's least normalized violation above which the feasibility phase runs before the multistart (measured:
#: 0.01-0.08 on the worksheet's and the Transrapid's channels, which have optima; about 1 on problems/sweep.toml's
#: grid, whose points have none but one).
FEASIBILITY_FIRST = 0.25
#: Starts are at least this fraction of the gain box's half-width apart (halved until tune.starts fit).
START_SPREAD = 0.2
#: The coarse delay model of the far starts (Pade order); the rounds per start are tune.rounds.
COARSE_ORDER = 6
#: A coarse start's SLSQP iterations and tolerance (:meth:`Tuner._solve_many`).
COARSE_ITERATIONS = 30
COARSE_FTOL = 1e-9
#: Two starts reached the same optimum when their objectives agree to this (relative) or their points to SAME_POINT.
SAME_OPTIMUM = 1e-5
SAME_POINT = 2e-3
#: A row holds when c >= -ROW_TOLERANCE (rows are normalized to 1; the check then judges the point strictly).
ROW_TOLERANCE = 1e-9
#: The feasibility phase's bound on its slack s (a limit missed by a factor 1 + s).
MAX_RELAXATION = 1e3
#: The trust region of the vertex steps (:meth:`Tuner._vertex`), in the NLP's variables (log gains).
VERTEX_RADIUS = 1e-3


@dataclass
class _Run:
    """One solve from one start: the point, whether it converged (rounds settled, SLSQP converged), the NLP's own
    objective and largest row violation there, the KKT residuals, and its statistics."""

    x: np.ndarray
    converged: bool
    status: str
    objective: float | None
    violation: float
    kkt: KKTResiduals | None
    iterations: int = 0
    evaluations: int = 0
    rounds: int = 0
    wall: float = 0.0
    start: int = 0
    order: int = TIME_PADE_ORDER
    nlp_values: dict = field(default_factory=dict)

    def info(self) -> dict:
        return {"return_status": self.status, "converged": self.converged, "iterations": self.iterations,
                "evaluations": self.evaluations, "rounds": self.rounds, "solve_time_s": self.wall, "start": self.start,
                "delay_model_order": self.order, "objective_nlp": self.objective, "row_violation": self.violation,
                "kkt": None if self.kkt is None else self.kkt.to_dict(), "method": "SLSQP (exact gradients, rows on peaks)"}


class Tuner:
    """The NLP of one channel's tuning: built once for a problem's loop, model set and limits; solved many times."""

    def __init__(self, problem, *, closed_form: bool | None = None, vehicle_modes: tuple = (), channel=None, model=None):
        # ``model``: the loop model to pose the NLP on instead of the problem's (the export's loop with the sampling
        # delay, LoopModel.with_sampling); everything else is the problem's.
        self.problem = problem
        self.spec = problem.section("tune")
        self.limits = problem.section("constraints")
        # The closed form assumes the ideal loop; closed-form mode poses and checks the spec there (Posing).
        self.posing = Posing.of(problem, channel=channel, vehicle_modes=vehicle_modes, model=model, closed_form=closed_form)
        self.closed_form = self.posing.closed_form
        self.model, self.models, self.limit_spec = self.posing.loop, self.posing.models, self.posing.spec
        if not self.closed_form:
            _require_bounded(problem, self.limits, self.model)
        self.bandwidth = problem.spec.bandwidth
        self.independent = self.spec.parametrization == "independent" and not self.closed_form
        self.n_z = 4 if self.independent else 3
        self._scales: dict = {}  # plant, objective -> the objective's scale
        self._screens: dict = {}  # plant, bound scale -> the screen of the starts
        self._posed_s = 0.0  # the last solve's time to pose its rows
        t0 = time.perf_counter()
        if self.closed_form:
            self._build_closed_form()
        self.build_time_s = time.perf_counter() - t0

    # ------------------------------------------------------------------ what the NLP is
    @property
    def all_factors(self) -> list[tuple[float, float, float]]:
        return self.models.factors

    def reference(self, plant: OperatingPoint) -> Gains:
        """The closed form at ``plant``: the point the variables are log factors on, and the centre of the gain box."""
        return closed_form_of(self.model, self.problem.spec.damping, self.problem.spec.bandwidth, plant).gains

    def rows(self, plant: OperatingPoint | None = None, *, order: int | None = None, bound_scale: dict | None = None) -> Rows:
        """The NLP's rows at ``plant`` (default the problem's), on the delay model of Pade ``order`` (default the
        accurate one): the object a solver evaluates, and the bench's candidate solvers share."""
        plant = plant or self.model.plant
        param = Parametrization(tuple(self.reference(plant).vector), self.independent)
        rows = Rows(self.model, self.models, self.limit_spec, param, plant=plant, bandwidth=self.bandwidth,
                    order=order or TIME_PADE_ORDER, bound_scale=bound_scale)
        rows.objective_scale = self._objective_scale(rows)
        return rows

    def bounds(self, rows: Rows) -> tuple[np.ndarray, np.ndarray]:
        """The variables' box: each gain (and wz) within a factor tune.gain_range of the closed form; t in [0, 1e3];
        a decay rate alpha in [0, 100] bandwidths."""
        span = math.log(self.spec.gain_range)
        lb, ub = np.full(rows.n_x, -span), np.full(rows.n_x, span)
        if rows.n_x > rows.n_z:
            lb[-1], ub[-1] = 0.0, (1e3 if rows.peak_objective else 100.0)
        return lb, ub

    def _objective_scale(self, rows: Rows) -> float:
        """The objective at the closed form, over the models (a screen's estimate: it only makes the NLP's objective
        O(1) at the start), remembered per plant."""
        if self.closed_form:
            return 1.0
        key = (tuple(rows.P[:, 0]), self.spec.objective)
        if key in self._scales:
            return self._scales[key]
        if rows.peak_objective:
            # The closed form's objective; where it is unstable on this loop (a frame car's roll channel), the median
            # over the stable designs of the screen: a scale, not a limit.
            values = self._screen(rows).objective
            finite = values[np.isfinite(values) & (values > 0)]
            value = float(values[0]) if math.isfinite(values[0]) and values[0] > 0 else (float(np.median(finite)) if finite.size else math.nan)
        elif self.spec.objective == "ise_gust":
            value = float(rows.ise(np.zeros(rows.n_z))[0])
        else:
            value = 1.0
        if not (math.isfinite(value) and value > 0):
            raise DesignFailure(f"the objective {self.spec.objective!r} is zero or undefined at the closed form, so it cannot be scaled")
        self._scales[key] = value
        return value

    # ------------------------------------------------------------------ solving
    def solve(self, plant: OperatingPoint | None = None, *, warm_start: dict | None = None,
              bound_scale: dict | None = None, progress: Callable | None = None) -> TuneResult:
        """Solve at ``plant`` (default: the problem's), check, and report.

        ``warm_start``: a previous result's ``warm_start`` (a sweep's neighbouring point, an alike channel): one solve
        from it; if that is not verified, the cold multistart. ``bound_scale``: LimitKey -> factor in (0, 1] on that
        limit's bound as the NLP holds it (an upper bound times it, a lower one divided by it), for a caller that
        judges the gains on a model the NLP does not see (the export's sampled loop); the check, and so the status,
        still judge every limit at its own bound. ``progress(text)`` is told what each phase does.
        """
        plant = plant or self.model.plant
        scale = {}
        for key, factor in (bound_scale or {}).items():
            if not isinstance(key, LimitKey):
                raise TypeError(f"bound_scale is keyed by LimitKey, not {key!r}")
            if not 0 < factor <= 1:
                raise ValueError(f"bound_scale[{key.label!r}] = {factor}: a factor must be in (0, 1] (the NLP never loosens a limit)")
            scale[key] = factor
        try:
            ref = self.reference(plant)
        except DesignFailure as exc:
            return self._failure(TuneStatus.FAILED, f"no closed-form reference: {exc}")
        started = time.perf_counter()
        if self.closed_form:
            self._posed_s = 0.0  # its NLP is built once, in __init__ (build_time_s)
            return self._timed(self._solve_closed_form(plant, ref, warm_start), started)
        say = progress or (lambda text: None)
        rows = self.rows(plant, bound_scale=scale)
        self._posed_s = time.perf_counter() - started
        lb, ub = self.bounds(rows)
        notes = []
        if warm_start is not None:
            x0 = np.asarray(warm_start.get("x", ()), dtype=float)
            if x0.shape != (rows.n_x,):
                notes.append(f"the warm start ({x0.size} variables) does not fit this NLP ({rows.n_x}): solved cold")
            else:
                say("warm start")
                run = self._solve_from(rows, np.clip(x0, lb, ub), lb, ub)
                result = self._result(run, rows, plant, ref, scale, {"warm_start": True})
                if result.ok:
                    return self._timed(result, started)
                notes.append(f"the warm start ended {result.status.value}: solved cold")
        # SLSQP, NNLS and HiGHS live in scipy.optimize (0.2-0.3 s to import): here, once, not in every forked worker.
        import scipy.optimize  # noqa: F401

        extra = []
        if float(np.min(self._screen(rows).violation)) > FEASIBILITY_FIRST:
            # Every screened design misses a limit by far (most points of a sweep past the feasible region): the global
            # min-max first, since the objective's starts would all begin far from feasible; where it finds a design
            # that meets every limit, the multistart runs too, with that design as one of its starts. An order, not a
            # verdict: either way no_feasible_design_found needs the min-max over the whole box to have failed.
            say("every screened design misses a limit by far: the feasibility phase first")
            first = self._feasibility(rows, plant, ref, scale, lb, ub, None, say)
            if first.gains is None or first.violated:
                return self._timed(self._inside_widened_tolerances(first, plant, ref, scale, lb, ub), started, notes)
            extra = [np.asarray(first.warm_start["x"], dtype=float)]
        result = self._multistart(rows, plant, ref, scale, lb, ub, say, extra)
        if extra and not _better(result, first, self.spec.objective == "max_decay_rate"):
            result = replace(first, solver=dict(first.solver, multistart=result.solver.get("multistart")))
        if not result.ok and result.gains is not None and result.violated and not extra:
            say("feasibility phase")
            result = self._feasibility(rows, plant, ref, scale, lb, ub, result, say)
        return self._timed(self._inside_widened_tolerances(result, plant, ref, scale, lb, ub), started, notes)

    def _inside_widened_tolerances(self, result: TuneResult, plant, ref, scale, lb, ub) -> TuneResult:
        """``result``, or its re-polish where the check missed limits only by a tolerance it widened.

        The rows hold each limit at its bound less the *stated* accuracy; where the check could not vouch for that
        accuracy at the point (a peak of a delay-shifted loop against Pade-28), it widens the value's tolerance, and an
        optimum at the bound then misses by a few 1e-9 although its value is within the bound: every design of the
        min-max then ends on that edge, and "no feasible design" would be false. The limits so missed are re-posed at
        the check's own tolerance (bound_scale) and the point polished once from there."""
        if result.ok or result.gains is None or not result.violated or result.warm_start is None:
            return result
        within = {}
        for c in result.violated:
            if c.key.kind == "gain_range" or c.value is None or not (math.isfinite(c.value) and c.value_tolerance > 0):
                return result
            if (c.value > c.bound) if c.sense == "upper" else (c.value < c.bound):
                return result  # a real miss, not only its tolerance
            factor = 1.0 / (1.0 + c.value_tolerance + 2 * ROW_TOLERANCE) if c.sense == "upper" else 1.0 - c.value_tolerance - 2 * ROW_TOLERANCE
            within[c.key] = scale.get(c.key, 1.0) * factor
        tighter = {**scale, **within}
        rows = self.rows(plant, bound_scale=tighter)
        x0 = np.clip(np.asarray(result.warm_start["x"], dtype=float), lb, ub)
        polished = self._result(self._solve_from(rows, x0, lb, ub), rows, plant, ref, tighter, {})
        if not polished.ok:
            return result
        message = (f"polished inside the check's widened tolerances of {', '.join(k.label for k in within)} (the check "
                   f"knew the value at the point before only to {max(c.value_tolerance for c in result.violated):.2g} "
                   "relative, wider than the rows' stated accuracy, and missed the bound by that alone)")
        return replace(polished, messages=polished.messages + (message,),
                       solver=dict(polished.solver, multistart=result.solver.get("multistart"),
                                   feasibility=result.solver.get("feasibility"), widened_tolerances=True))

    def _timed(self, result: TuneResult, started: float, notes=()) -> TuneResult:
        """``result`` with the whole solve's wall time (every start and phase) and the time to pose its NLP (the rows at
        this plant) beside it."""
        solver = dict(result.solver, wall_time_s=time.perf_counter() - started, build_time_s=self.build_time_s + self._posed_s)
        return replace(result, solver=solver, messages=tuple(notes) + result.messages)

    def _solve_from(self, rows: Rows, x0, lb, ub, *, relaxed: bool = False, start: int = 0) -> _Run:
        """:meth:`_solve_many` of one start."""
        return self._solve_many(rows, [x0], lb, ub, relaxed=relaxed, starts=[start])[0]

    def _solve_spread(self, rows: Rows, X0, lb, ub, *, relaxed: bool = False, say: Callable | None = None) -> list[_Run]:
        """:meth:`_solve_many` of the starts X0, split over the cores (each core's share in lockstep), in start order."""
        K = len(X0)
        groups = [list(range(K))[g::max(1, min(usable_cores(), K))] for g in range(max(1, min(usable_cores(), K)))]
        done = fork_map(lambda group: self._solve_many(rows, [X0[k] for k in group], lb, ub, relaxed=relaxed, starts=group,
                                                       say=say, of=K), groups)
        runs = {r.start: r for part in done for r in part}
        return [runs[k] for k in range(K)]

    def _solve_many(self, rows: Rows, X0, lb, ub, *, relaxed: bool = False, starts=None, say: Callable | None = None,
                    of: int | None = None) -> list[_Run]:
        """Rounds of SLSQP on the rows near their bounds at each start's current point, until the rescan at a solution
        finds no row it did not carry past its bound; every start in lockstep (one batched evaluation serves all).
        ``relaxed``: the feasibility phase, min s with every limit row c + s >= 0 (stability rows hard)."""
        t0 = time.perf_counter()
        K = len(X0)
        starts = list(range(K)) if starts is None else list(starts)
        X = [np.clip(np.asarray(x, dtype=float), lb, ub) for x in X0]
        n_x, n_z = rows.n_x, rows.n_z
        found = rows.scan_many(np.array(X))
        # A far start on the coarse model only has to find its basin (the polish converges on the accurate one, the
        # feasibility phase's from its least-violating points): a looser tolerance, and a start still wandering after
        # COARSE_ITERATIONS stops (the starts run in lockstep, so one straggler held every other).
        coarse = rows.order < TIME_PADE_ORDER
        maxiter = min(COARSE_ITERATIONS, self.spec.max_iterations) if coarse else self.spec.max_iterations
        ftol = COARSE_FTOL if coarse else 1e-12
        iterations, evaluations = [0] * K, [0] * K
        status, converged, done, rounds = ["not solved"] * K, [False] * K, [False] * K, [0] * K
        slack = [0.0] * K
        for _ in range(self.spec.rounds):
            todo = [k for k in range(K) if not done[k]]
            if not todo:
                break
            for k in todo:
                rounds[k] += 1
            sets = {k: (found[k].without_objective() if relaxed else found[k]) for k in todo}
            if not relaxed:
                X = [self._feasible_epigraph(rows, X[k], found[k]) if k in sets else X[k] for k in range(K)]
            values = dict(zip(todo, rows.evaluate_many(np.array([X[k] for k in todo]), [sets[k] for k in todo])))
            for k in todo:
                evaluations[k] += 1
            hard = {k: np.concatenate([np.zeros(len(sets[k].time.peaks) + len(sets[k].frequency.kind), dtype=bool),
                                       sets[k].poles.what == "stability"]) for k in todo}
            solve, v0, bounds = [], [], []
            for k in todo:
                c0, J0 = values[k]
                if relaxed:
                    soft = ~hard[k]
                    s0 = min(max(float(-np.min(c0[soft])) if soft.any() else 0.0, 0.0) * 1.01 + 1e-3, MAX_RELAXATION)
                    lo, hi = np.append(lb, 0.0), np.append(ub, MAX_RELAXATION)
                    if n_x > n_z:  # the objective's own variable is held (not part of the phase)
                        lo[n_z] = hi[n_z] = X[k][n_z]
                    solve.append(k), v0.append(np.append(X[k], s0)), bounds.append((lo, hi))
                    continue
                f0, g0 = self._objective(rows, X[k])
                if float(np.min(c0)) >= -1e-12 and kkt_residuals(g0, c0, J0, X[k], lb, ub).ok:
                    # Already an optimum of these rows (a warm start from it): SLSQP at a degenerate vertex of more
                    # active rows than variables wanders for a dozen iterations before it stops there.
                    status[k] = "SLSQP: the start is a KKT point of the rows"
                    continue
                solve.append(k), v0.append(X[k].copy()), bounds.append((lb, ub))
            if solve:
                def evaluate(ks, points, solve=solve, sets=sets, hard=hard):
                    index = [solve[i] for i in ks]
                    outs = rows.evaluate_many(np.array([p[:n_x] for p in points]), [sets[k] for k in index])
                    result = []
                    for k, p, (c, J) in zip(index, points, outs):
                        evaluations[k] += 1
                        if relaxed:
                            g = np.zeros(len(p))
                            g[-1] = 1.0
                            soft = (~hard[k]).astype(float)
                            result.append((p[-1], g, c + p[-1] * soft, np.hstack([J, soft[:, None]])))
                        else:
                            f, g = self._objective(rows, p)
                            result.append((f, g, c, J))
                    return result

                with uncaught_by_solvers():
                    results = solve_many(v0, bounds, evaluate, maxiter=maxiter, ftol=ftol)
                for k, res in zip(solve, results):
                    iterations[k] += res.nit
                    status[k] = f"SLSQP: {res.message}"
                    X[k] = res.x[:n_x]
                    slack[k] = float(res.x[-1]) if relaxed else 0.0
                    if not res.success:
                        done[k], converged[k] = True, False
            # Rescan at each solution: a peak the rows did not carry past its bound starts another round from there.
            live = [k for k in todo if not done[k]]
            if live:
                fresh = rows.scan_many(np.array([X[k] for k in live]))
                checks = rows.evaluate_many(np.array([X[k] for k in live]), fresh, gradient=False)
                for k, r, (c, _) in zip(live, fresh, checks):
                    found[k] = r
                    # Every row the solve must hold: the limits, and (not in the feasibility phase) the objective's
                    # epigraph too (an objective peak the rows missed reads the objective low).
                    # The slack relaxes the limits only: the stability rows stay hard, as in the solve.
                    mask = r.limit_mask() if relaxed else np.ones(len(c), dtype=bool)
                    soft = mask & ~r.stability_mask() if relaxed else np.zeros(len(c), dtype=bool)
                    missed = float(np.min(c[mask] + slack[k] * soft[mask])) if mask.any() else 0.0
                    if missed >= -ROW_TOLERANCE:
                        done[k], converged[k] = True, True
            for k in todo:
                if done[k] and not converged[k]:
                    found[k] = rows.scan(X[k])
            if say is not None:
                say(self._progress_line(rows, X, done, converged, starts, of, relaxed, slack))
        for k in range(K):
            if not done[k]:
                status[k] = f"rows did not settle in {self.spec.rounds} rounds (tune.rounds)"
        if not relaxed and not coarse:  # a coarse optimum is only a start for the polish: no vertex, no KKT test
            for k in range(K):
                if converged[k]:
                    X[k], steps = self._vertex(rows, X[k], found[k], lb, ub)
                    evaluations[k] += steps
        finals = rows.evaluate_many(np.array(X), found)
        wall = time.perf_counter() - t0
        out = []
        for k, (c, J) in enumerate(finals):
            mask = found[k].limit_mask() if relaxed else np.ones(len(c), dtype=bool)
            violation = float(-np.min(c[mask])) if mask.any() else -math.inf
            objective = kkt = None
            if not relaxed:
                f, grad = self._objective(rows, X[k])
                objective = self._objective_si(rows, X[k], f)
                if converged[k] and not coarse:
                    kkt = kkt_residuals(grad, c, J, X[k], lb, ub)
            out.append(_Run(X[k], converged[k], status[k], objective, violation, kkt, iterations[k], evaluations[k], rounds[k],
                            wall, starts[k], rows.order, self._nlp_values(rows, found[k], c)))
        return out

    def _progress_line(self, rows: Rows, X, done, converged, starts, of, relaxed: bool, slack) -> str:
        """"starts 1, 3, 5 of 8: 2 settled, best 1.906e-03 in": the starts this process solves, in display units."""
        label = ", ".join(str(k + 1) for k in starts) if of else ""
        head = f"start{'s' if len(starts) > 1 else ''} {label} of {of}: " if of else ""
        head += f"{sum(done)} of {len(X)} settled"
        if relaxed:
            return head + f", least violation {min(slack):.3g}"
        best = [self._objective_si(rows, X[k], self._objective(rows, X[k])[0]) for k in range(len(X)) if converged[k]]
        if not best:
            return head
        value = min(best) if self.spec.objective != "max_decay_rate" else max(best)
        unit = "1/s" if self.spec.objective == "max_decay_rate" else ("m^2 s" if self.spec.objective == "ise_gust" else "m")
        return head + f", best {limit_value(value, unit, Display(self.problem.display))}"

    def _vertex(self, rows: Rows, x, found, lb, ub, steps: int = 4) -> tuple[np.ndarray, int]:
        """Sequential linear programming onto the vertex of the rows the optimum rests on. SLSQP stops where its objective
        no longer moves by ``ftol``; at a degenerate vertex (more rows active than variables, e.g. one peak at two
        models with nearly the same gradient) that left an active row 1e-5 short of its bound and the KKT residuals
        failed. Each step is the LP min grad f . d s.t. c + J d >= 0 within a trust region (HiGHS), then Newton's
        method on the rows tight in it (c_A + J_A d = 0, least norm: the LP's own tolerance is 1e-7); kept only where
        every row holds to 1e-12 and the objective is no worse. Returns (the point, the evaluations spent)."""
        import scipy.optimize

        used, radius = 0, VERTEX_RADIUS
        c, J = rows.evaluate(x, found)
        used += 1
        for _ in range(steps):
            f, g = self._objective(rows, x)
            if kkt_residuals(g, c, J, x, lb, ub).ok and np.min(c) >= -1e-12:
                break
            box = [(max(lo - v, -radius), min(hi - v, radius)) for v, lo, hi in zip(x, lb, ub)]
            lp = scipy.optimize.linprog(g[: rows.n_x], A_ub=-J, b_ub=c, bounds=box, method="highs")
            if lp.status != 0:
                break
            tight = np.flatnonzero(c + J @ lp.x <= 1e-7)
            trial = np.clip(x + lp.x, lb, ub)
            for _ in range(3):  # Newton on the tight rows: the LP's vertex to rounding
                c_trial, J_trial = rows.evaluate(trial, found)
                used += 1
                if not len(tight) or np.max(np.abs(c_trial[tight])) <= 1e-14:
                    break
                free = np.flatnonzero((trial - lb > 1e-13) & (ub - trial > 1e-13))
                d = np.zeros(rows.n_x)
                d[free] = np.linalg.lstsq(J_trial[np.ix_(tight, free)], -c_trial[tight], rcond=None)[0]
                trial = np.clip(trial + d, lb, ub)
            c_trial, J_trial = rows.evaluate(trial, found)
            used += 1
            f_trial, _ = self._objective(rows, trial)
            if np.min(c_trial) < -1e-12 or f_trial > f + 1e-14 * max(1.0, abs(f)):
                radius *= 0.1
                continue
            x, c, J = trial, c_trial, J_trial
        return x, used

    def _feasible_epigraph(self, rows: Rows, x, found) -> np.ndarray:
        """Start the epigraph variable t at the objective's current peak, on its feasible side."""
        x = np.array(x, dtype=float)
        if rows.peak_objective:
            obj = found.time.limit < 0
            peak = float(np.max(np.abs(found.time.peaks.value[obj]))) if obj.any() else 0.0
            x[rows.n_z] = max(1e-3, (1 + 1e-12) * peak / rows.objective_scale)  # on the epigraph: SLSQP took 13 iterations back from 1e-3 above it
        elif self.spec.objective == "max_decay_rate":
            # alpha starts at the smallest decay rate over the models (in bandwidths), just inside its rows.
            x[rows.n_z] = 0.0
            c, _ = rows.evaluate(x, found, gradient=False)
            own = (found.poles.what == "objective")
            offset = len(found.time.peaks) + len(found.frequency.kind)
            x[rows.n_z] = max(0.0, 0.999 * float(np.min(c[offset:][own]))) if own.any() else 0.0
        return x

    def _objective(self, rows: Rows, v):
        """(f, grad f) of the NLP's objective at v (its first n_x entries)."""
        g = np.zeros(len(v))
        if rows.peak_objective:
            g[rows.n_z] = 1.0
            return float(v[rows.n_z]), g
        if self.spec.objective == "max_decay_rate":
            g[rows.n_z] = -1.0
            return -float(v[rows.n_z]), g
        value, grad = rows.ise(v[: rows.n_z])
        g[: rows.n_z] = grad / rows.objective_scale
        return value / rows.objective_scale, g

    def _objective_si(self, rows: Rows, x, f: float) -> float:
        if rows.peak_objective or self.spec.objective == "ise_gust":
            return f * rows.objective_scale
        return -f * self.bandwidth  # the decay rate itself (alpha in bandwidths)

    def _nlp_values(self, rows: Rows, found, c) -> dict:
        """The NLP's own value of each limit at its point (worst row), by limit key: what it held the check's to."""
        out = {}
        nt, nf = len(found.time.peaks), len(found.frequency.kind)
        spec = self.limit_spec
        for k, item in enumerate(spec.items):
            sel_t = np.flatnonzero(found.time.limit == k)
            sel_f = np.flatnonzero(found.frequency.limit == k)
            values = []
            if len(sel_t):
                values += list(np.abs(found.time.peaks.value[sel_t]))
            if len(sel_f):
                b = found.frequency.bound[sel_f]
                cf = c[nt + sel_f]
                upper = item.sense == "upper"
                values += list(b * (1 - cf) if upper else b * (1 + cf))
            sel_p = np.flatnonzero(found.poles.limit == k)
            if len(sel_p):  # damping and decay rate: lower limits, rows c = value / bound - 1
                values += list(found.poles.bound[sel_p] * (1 + c[nt + nf + sel_p]))
            if values:
                out[item.key] = float(max(values) if item.sense == "upper" else min(values))
        return out

    # ------------------------------------------------------------------ the multistart
    def _screen_points(self, rows: Rows, count: int, *, whole_box: bool = False) -> np.ndarray:
        """The designs a screen evaluates: the closed form's neighbourhood, then Halton points over the gain box."""
        span = math.log(self.spec.gain_range)
        points = []
        if not whole_box:
            # Ki up and Kf down repair the closed form's broken limits on the worksheet's loop (coil, Ms).
            axes = [np.array([-0.5, 0.0, 0.5])] * (rows.n_z - 2) + [np.array([0.0, 0.75, 1.5]), np.array([-1.0, -0.5, 0.0])]
            axes = [np.clip(a, -span, span) for a in axes]
            points += list(np.array(np.meshgrid(*axes, indexing="ij")).reshape(len(axes), -1).T)
        points += list((2 * _halton(count, rows.n_z) - 1) * span)
        return np.array(points)

    def _screen(self, rows: Rows):
        """The screen of the starts (:func:`screen_designs`; the closed form first, then :meth:`_screen_points`), once per
        plant and bound scale: the objective's scale and the starts read the same one."""
        key = (tuple(rows.P[:, 0]), tuple(sorted((k.label, f) for k, f in rows.bound_scale.items())))
        if key not in self._screens:
            Z = np.vstack([np.zeros(rows.n_z), self._screen_points(rows, SCREENED)])
            self._screens[key] = screen_designs(rows, Z, order=COARSE_ORDER)
        return self._screens[key]

    def _starts(self, rows: Rows, lb, ub) -> tuple[list[np.ndarray], dict]:
        """``tune.starts`` distinct starts from the screen: feasible designs by objective, then the least violating."""
        found = self._screen(rows)
        Z = found.z
        order = [int(i) for i in np.lexsort((found.objective, np.maximum(found.violation, 0.0))) if np.isfinite(found.violation[i])]
        # The best screened point, then the best of the rest at least `spread` (log units) from every start chosen: starts
        # in distinct basins, not eight around the closed form (a better basin of the short-horizon worksheet loop lay
        # 2.8 from it, and no start found it).
        chosen, spread = [], START_SPREAD * math.log(self.spec.gain_range)
        while len(chosen) < min(self.spec.starts, len(order)) and spread > 1e-3:
            for i in order:
                if i not in chosen and all(np.max(np.abs(Z[i] - Z[j])) >= spread for j in chosen):
                    chosen.append(i)
                    if len(chosen) == self.spec.starts:
                        break
            spread *= 0.5
        if not chosen:
            chosen = [int(np.argmin(found.violation))]
        starts = []
        for i in chosen:
            x = np.zeros(rows.n_x)
            x[: rows.n_z] = Z[i]
            starts.append(np.clip(x, lb, ub))
        stats = {"screened": int(len(Z)), "stable": int(found.stable.sum()), "feasible_on_screen": int((found.violation <= 0).sum()),
                 "delay_model_order": COARSE_ORDER}
        return starts, stats

    def _multistart(self, rows: Rows, plant, ref, scale, lb, ub, say, extra=()) -> TuneResult:
        """The screened starts (and ``extra`` ones) solved on the coarse delay model (on the cores), their distinct optima
        polished on the accurate one and checked; the best verified one is the design."""
        starts, screen = self._starts(rows, lb, ub)
        starts = [np.clip(x, lb, ub) for x in extra] + starts
        coarse = self.rows(plant, order=COARSE_ORDER, bound_scale=scale) if len(starts) > 1 else None
        say(f"{len(starts)} start{'s' if len(starts) != 1 else ''} on the coarse delay model")
        if coarse is not None:
            runs = self._solve_spread(coarse, starts, lb, ub, say=say)
        else:
            runs = [_Run(starts[0], True, "screened start", None, math.inf, None)]
        # Distinct optima, best first: converged runs that meet their rows, by objective (the decay rate is maximised).
        maximise = self.spec.objective == "max_decay_rate"

        def loss(r: _Run) -> float:
            return -r.objective if maximise else r.objective

        good = [r for r in runs if r.converged and r.violation <= ROW_TOLERANCE and r.objective is not None and r.objective > 0]
        good.sort(key=loss)
        clusters: list[list[_Run]] = []
        for r in good:
            for cl in clusters:
                head = cl[0]
                if abs(r.objective - head.objective) <= SAME_OPTIMUM * abs(head.objective) or \
                        np.max(np.abs(r.x[: rows.n_z] - head.x[: rows.n_z])) <= SAME_POINT:
                    cl.append(r)
                    break
            else:
                clusters.append([r])
        candidates = [cl[0] for cl in clusters[:3]] or sorted(runs, key=lambda r: (not r.converged, r.violation))[:2]
        best, polished = None, []
        for k, cand in enumerate(candidates):
            say(f"polishing optimum {k + 1} of {len(candidates)}")
            run = self._solve_from(rows, cand.x, lb, ub, start=cand.start)
            result = self._result(run, rows, plant, ref, scale, {})
            polished.append({"start": cand.start, "coarse_objective": cand.objective, "objective": result.objective,
                             "status": result.status.value})
            if best is None or _better(result, best, maximise):
                best = result
            if k == 0 and result.ok and len(clusters) > 1:
                # A second distinct optimum is polished only if the coarse model put it within 1 % of the first.
                if loss(clusters[1][0]) > loss(clusters[0][0]) + 0.01 * abs(clusters[0][0].objective):
                    break
        objectives = [r.objective for r in runs if r.objective is not None and r.converged]
        best_coarse = clusters[0][0].objective if clusters else None
        stats = {"starts": len(starts), "screen": screen, "coarse_statuses": [r.status for r in runs],
                 "coarse_objectives": [r.objective for r in runs], "coarse_iterations": [r.iterations for r in runs],
                 "coarse_wall_time_s": [r.wall for r in runs], "distinct_optima": len(clusters),
                 "reached_best": len(clusters[0]) if clusters else 0, "best_coarse_objective": best_coarse,
                 "spread": (max(objectives) - min(objectives)) if objectives else None, "polished": polished,
                 "same_optimum_tolerance": SAME_OPTIMUM}
        return replace(best, solver=dict(best.solver, multistart=stats))

    def _feasibility(self, rows: Rows, plant, ref, scale, lb, ub, result: TuneResult, say) -> TuneResult:
        """No start reached a design that meets every limit: the least largest normalized violation, a min-max over the
        whole gain box, from the most promising stable points of a wide screen; unstable points are passed over (the
        next screened point takes their place). A point that meets every limit restarts the tuning from it."""
        Z = self._screen_points(rows, FEASIBILITY_SCREENED, whole_box=True)
        found = screen_designs(rows, Z, order=COARSE_ORDER)
        order = [int(i) for i in np.argsort(found.violation) if np.isfinite(found.violation[i])]
        chosen = []
        for i in order:
            if all(np.max(np.abs(Z[i] - Z[j])) > 0.2 for j in chosen):
                chosen.append(i)
            if len(chosen) == FEASIBILITY_STARTS:
                break
        if result is not None and result.warm_start and "x" in result.warm_start:
            seeds = [np.asarray(result.warm_start["x"], dtype=float)]
        else:
            seeds = []
        for i in chosen:
            x = np.zeros(rows.n_x)
            x[: rows.n_z] = Z[i]
            seeds.append(x)
        coarse = self.rows(plant, order=COARSE_ORDER, bound_scale=scale)
        say(f"feasibility phase: {len(seeds)} starts over the whole gain box")
        runs = self._solve_spread(coarse, seeds, lb, ub, relaxed=True, say=say)
        runs.sort(key=lambda r: r.violation)
        best, least = result, (max_violation(result.constraints) if result is not None else math.inf)
        tried = []
        # The coarse min-max's least-violating point, and its next distinct levels within 10 % of it, polished on the
        # accurate model and judged by the check: the reported least violation is the least the check found, at those
        # points or at the objective phase's (``result``) if none of them beats it. Starts that end at the same level (a flat min-max: one limit that some gains do not move)
        # are one point.
        distinct = []
        for r in runs:
            if not math.isfinite(r.violation):
                continue
            if distinct and r.violation > distinct[0].violation + 0.1 * abs(distinct[0].violation) + 1e-6:
                break
            if all(abs(r.violation - q.violation) > 1e-3 * abs(q.violation) + 1e-9 for q in distinct):
                distinct.append(r)
            if len(distinct) == FEASIBILITY_POLISHED:
                break
        for r in distinct:
            polished = self._solve_from(rows, r.x, lb, ub, relaxed=True, start=r.start)
            tried.append(polished.violation)
            if polished.violation <= ROW_TOLERANCE:
                # A point that meets every row (to the rows' own tolerance): the objective's solve from there.
                run = self._solve_from(rows, polished.x, lb, ub, start=r.start)
                restarted = self._result(run, rows, plant, ref, scale, {})
                if restarted.ok:
                    message = (f"found from the feasibility phase's point at start {r.start} (no screened design, or no "
                               "start of the multistart, met every limit)")
                    earlier = result.solver.get("multistart") if result is not None else None
                    return replace(restarted, messages=restarted.messages + (message,),
                                   solver=dict(restarted.solver, multistart=earlier,
                                               feasibility={"starts": len(seeds), "row_violations": [x.violation for x in runs]}))
                candidate = restarted
            else:
                candidate = self._result(polished, rows, plant, ref, scale, {})
            if max_violation(candidate.constraints) < least:
                best, least = candidate, max_violation(candidate.constraints)
        if best is None:
            return self._failure(TuneStatus.NO_FEASIBLE_DESIGN_FOUND, f"no stable design among the {len(Z)} screened over the "
                                 "whole gain box, and none of the min-max's starts ended at a stable point (a search, not a proof)")
        if least <= 0:
            return best  # a design that meets every limit exists (this one); its status says why it is not optimal
        worst = sorted(best.violated, key=lambda c: -normalized_violation(c))
        binding = [c.name for c in worst if normalized_violation(c) >= 0.5 * least] or [worst[0].name]
        stats = {"starts": len(seeds), "screened": len(Z), "stable_on_screen": int(found.stable.sum()),
                 "least_max_normalized_violation": least, "gains": best.gains.to_dict() if best.gains is not None else None,
                 "binding_limits": binding, "row_violations": [x.violation for x in runs], "polished_violations": tried,
                 "search": "min-max of the normalized limits over the whole gain box (SLSQP), from the least-violating "
                           "stable points of a Halton screen"}
        message = (f"no feasible design found by a min-max over the whole gain box from {len(seeds)} starts (a search, not "
                   f"a proof): the least largest normalized violation is {least:.3g}, at {', '.join(binding)}")
        solver = dict(best.solver, least_violation=stats)
        if result is not None and "multistart" in result.solver:
            solver["multistart"] = result.solver["multistart"]
        return replace(best, status=TuneStatus.NO_FEASIBLE_DESIGN_FOUND, messages=best.messages + (message,), solver=solver)

    # ------------------------------------------------------------------ judging a point
    def _result(self, run: _Run, rows: Rows, plant, ref: Gains, scale, extra: dict) -> TuneResult:
        """The check at the run's point decides the status."""
        gains = Gains(*map(float, rows.param.gains(run.x[: rows.n_z])))
        table = check(self.model, gains.vector, self.models, self.limit_spec, plant=plant)
        constraints = [replace(c, nlp_value=run.nlp_values.get(c.key)) for c in table.limits]
        constraints += self._range_rows(run.x, gains, ref, rows)
        violated = [c for c in constraints if not c.satisfied]
        if run.converged:
            kkt_ok = run.kkt is not None and run.kkt.ok  # no KKT test (a feasibility point): never "optimal"
            status = TuneStatus.OPTIMAL if not violated and kkt_ok else TuneStatus.NOT_VERIFIED
        elif "Iteration limit" in run.status or "did not settle" in run.status:
            status = TuneStatus.ITERATION_LIMIT
        else:
            status = TuneStatus.FAILED
        messages = ()
        if run.converged and run.kkt is not None and not run.kkt.ok:
            k = run.kkt
            messages += (f"the solver stopped where the KKT residuals exceed {KKT_TOLERANCE:g} (stationarity {k.stationarity:.2e}, "
                         f"rows {k.primal:.2e}): not a verified optimum",)
        binding = [c.name for c in constraints if c.key is not None and c.key.kind == "gain_range"]
        if binding:
            messages += (f"the answer depends on tune.gain_range, not on a physical limit: {', '.join(binding)} at its bound",)
        if scale:
            messages += tuple(f"rows of {key.label!r} held to {factor:.6g} of the limit at the caller's request (bound_scale)"
                              for key, factor in scale.items())
        solver = dict(run.info(), **extra)
        warm = {"x": [float(v) for v in run.x], "n_x": int(rows.n_x), "parametrization": self.spec.parametrization}
        analytic = ref.to_dict(math.sqrt(plant.stiffness / plant.mass))
        return TuneResult(status, gains, table.objective, constraints, table.robustness, solver, analytic, list(table.models), warm,
                          messages, self.spec.objective)

    def _range_rows(self, x, gains: Gains, ref: Gains, rows: Rows) -> list[Limit]:
        """The decision variables' box (tune.gain_range around the closed form), listed where it binds."""
        names = rows.param.names
        span = math.log(self.spec.gain_range)
        out = []
        for k, name in enumerate(names):
            if abs(abs(x[k]) - span) > 1e-6 * span:
                continue
            tuned = gains.omega_z if name == "omega_z" else getattr(gains, name)
            closed = ref.omega_z if name == "omega_z" else getattr(ref, name)
            upper = x[k] > 0
            bound = closed * (self.spec.gain_range if upper else 1 / self.spec.gain_range)
            out.append(Limit.check(LimitKey("gain_range", variable=name), tuned, bound, "upper" if upper else "lower",
                                   Gains.UNITS[name], tolerance=math.expm1(1e-6 * span), nlp_value=tuned))
        return out

    def _failure(self, status, message) -> TuneResult:
        return TuneResult(status, None, None, [], {}, {"return_status": message}, {}, [], None, (message,))

    # ------------------------------------------------------------------ closed-form mode (IPOPT on the spec's equations)
    def _build_closed_form(self) -> None:
        """The worksheet's spec as equality constraints: its only solution is the closed form.

        A normal-conducting magnet's loop has a fourth pole, -p4, the current's lag adds: the target is the worksheet's
        three poles times (s + p4), p4 a fifth variable (design.analytic.normal_conducting_closed_form)."""
        z = ca.SX.sym("z", 3)
        p = ca.SX.sym("p", 7)  # m, Kz, KIc, ref Ka, ref Kv, ref Ki, ref Kf
        m, kz, kic, ref_kv, ref_ki, ref_kf = p[0], p[1], p[2], p[4], p[5], p[6]
        wz = 2.0 / ref_kv * ca.exp(z[0])
        gains = ca.vertcat(1.0 / wz**2, 2.0 / wz, ref_ki * ca.exp(z[1]), ref_kf * ca.exp(z[2]))
        self._gains_fn = ca.Function("gains", [z, p], [gains], ["z", "p"], ["gains"])
        w_cl = ca.SX.sym("w_cl")
        ideal = self.model.ideal
        A = closed_loop_function(ideal.structure)(gains, ca.vertcat(m, kz, kic), ca.DM(ideal.loop_parameters))[0]
        zeta = self.problem.spec.damping
        wol = ca.sqrt(kz / m)
        scale = self.problem.spec.bandwidth
        got = characteristic_coefficients(A, scale)
        want = [1, (wol + 2 * zeta * w_cl) / scale, (w_cl**2 + 2 * zeta * w_cl * wol) / scale**2, wol * w_cl**2 / scale**3]
        fourth = ca.SX.sym("p4") if ideal.structure.normal_conducting else None
        if fourth is not None:  # the target times (s + p4), in units of the scale
            r = fourth / scale
            want = [1] + [want[k] + r * want[k - 1] for k in (1, 2, 3)] + [r * want[3]]
        # The target's factor (s + wOL) is the cancellation; Routh rows keep the solve on the stable root (the equations
        # also admit non-physical roots).
        routh = routh_first_column(got)
        matched = range(1, len(want))
        g = ca.vertcat(*[got[k] - want[k] for k in matched], *routh)
        self._lbg = np.array([0.0] * len(matched) + [1e-10] * len(routh))
        self._ubg = np.array([0.0] * len(matched) + [np.inf] * len(routh))
        x = ca.vertcat(z, w_cl) if fourth is None else ca.vertcat(z, w_cl, fourth)
        nlp = {"x": x, "p": p, "f": ca.SX(0), "g": g}
        options = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": self.spec.max_iterations,
                   "ipopt.mu_strategy": "adaptive", "ipopt.tol": 1e-12, "ipopt.acceptable_tol": 1e-10,
                   "ipopt.constr_viol_tol": 1e-9, "ipopt.acceptable_constr_viol_tol": 1e-8, "show_eval_warnings": False}
        self._solver_cold = ca.nlpsol("tune_cold", "ipopt", nlp, options)
        warm = dict(options, **{"ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-6,
                                "ipopt.warm_start_slack_bound_push": 1e-6, "ipopt.warm_start_mult_bound_push": 1e-6,
                                "ipopt.mu_init": 1e-4})
        self._solver_warm = ca.nlpsol("tune_warm", "ipopt", nlp, warm)
        self._lbx, self._ubx = np.full(4, -3.0), np.full(4, 3.0)
        self._lbx[3] = self._ubx[3] = self.problem.spec.bandwidth  # the spec fixes the bandwidth
        if fourth is not None:  # p4 stable, anywhere up to far beyond the current's bandwidth
            self._lbx, self._ubx = np.append(self._lbx, 0.0), np.append(self._ubx, 1e3 * self.model.current_bandwidth)

    def _solve_closed_form(self, plant, ref: Gains, warm_start) -> TuneResult:
        params = [plant.mass, plant.stiffness, plant.current_gain, *ref.vector]
        if warm_start is not None and len(warm_start.get("x", ())) == len(self._lbx) and "lam_x" in warm_start:
            x0, solver = np.asarray(warm_start["x"], dtype=float), self._solver_warm
            extra = {"lam_x0": warm_start["lam_x"], "lam_g0": warm_start["lam_g"]}
        else:
            # Deliberately not the answer: the closed-form check must find the closed form, not start on it.
            x0 = np.array([0.25, -0.2, 0.3, self.problem.spec.bandwidth])
            if len(self._lbx) == 5:  # the fourth pole from the current's bandwidth, not its closed-form place
                x0 = np.append(x0, self.model.current_bandwidth)
            solver, extra = self._solver_cold, {}
        t0 = time.perf_counter()
        with uncaught_by_solvers():
            sol = solver(x0=x0, p=params, lbx=self._lbx, ubx=self._ubx, lbg=self._lbg, ubg=self._ubg, **extra)
        stats = solver.stats()
        x_opt = np.array(sol["x"]).ravel()
        gains = Gains(*map(float, np.array(self._gains_fn(x_opt[:3], params)).ravel()))
        table = check(self.model, gains.vector, self.models, self.limit_spec, plant=plant)
        done = stats["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        status = TuneStatus.OPTIMAL if done and table.satisfied else (TuneStatus.NOT_VERIFIED if done else TuneStatus.FAILED)
        solver_info = {"iterations": int(stats.get("iter_count", -1)), "return_status": stats["return_status"],
                       "solve_time_s": time.perf_counter() - t0, "build_time_s": self.build_time_s, "objective_nlp": float(sol["f"])}
        warm = {"x": x_opt.tolist(), "lam_x": np.array(sol["lam_x"]).ravel().tolist(), "lam_g": np.array(sol["lam_g"]).ravel().tolist()}
        analytic = ref.to_dict(math.sqrt(plant.stiffness / plant.mass))
        return TuneResult(status, gains, 0.0, list(table.limits), table.robustness, solver_info, analytic, list(table.models), warm)


def _better(a: TuneResult, b: TuneResult, maximise: bool) -> bool:
    """Whether ``a`` is a better design than ``b``: verified beats not, then the check's objective."""
    if a.ok != b.ok:
        return a.ok
    if not a.ok:
        return max_violation(a.constraints) < max_violation(b.constraints)
    if a.objective is None or b.objective is None:
        return b.objective is None and a.objective is not None
    return a.objective > b.objective if maximise else a.objective < b.objective


def _halton(count: int, dims: int) -> np.ndarray:
    """The first ``count`` points (from 1) of the Halton sequence in [0, 1)^dims: radical inverses in the first primes."""
    primes = (2, 3, 5, 7, 11, 13)[:dims]
    out = np.zeros((count, dims))
    for d, base in enumerate(primes):
        for i in range(count):
            k, f, value = i + 1, 1.0, 0.0
            while k:
                f /= base
                value += f * (k % base)
                k //= base
            out[i, d] = value
    return out


def _require_bounded(problem, lim, model) -> None:
    """Bad input (exit 2), not a design failure: a tuning problem whose limits cannot bound the gains.

    Without any limit every objective runs to the gain box; robustness limits alone on an ideal loop (no coil lag,
    sensor filter or delay) hold for arbitrarily fast loops, so the optimum is again the box.
    """
    time_limits = (lim.coil_limit_scenarios == "all" or problem.limits.superconductor_ramp_rate > 0
                   or problem.section("magnet").normal_conducting  # its current, voltage and flux limits
                   or any(v > 0 for v in (lim.gust_gap, lim.descent_gap, lim.step_gap, lim.combined_gap)))
    robustness_limits = any(v > 0 for v in (lim.max_sensitivity, lim.phase_margin, lim.delay_margin, lim.gain_margin_upper,
                                            lim.gain_margin_lower, lim.damping_min, lim.decay_rate_min))
    s = model.structure
    ideal = not (s.coil_lag or s.sensor_filter or s.pade_order)
    if not time_limits and not robustness_limits:
        raise ProblemError(problem.source, "constraints", "the tuning problem has no limit at all, so it is unbounded",
                           "add a limit (e.g. constraints.gust_gap, limits.superconductor_ramp_rate) or set tune.closed_form = true")
    if not time_limits and ideal:
        raise ProblemError(problem.source, "constraints", "robustness limits alone on an ideal loop (no coil lag, sensor "
                           "filter or delay) do not bound the gains, so the problem is unbounded",
                           "add [loop] dynamics (coil_time_constant, sensor_bandwidth, delay) or a time limit")


def tune(problem) -> TuneResult:
    """Build and solve the problem's tuning NLP once."""
    return Tuner(problem).solve()


def tuning_leads(channels) -> list[int]:
    """For each channel, the first channel that poses the same tuning problem up to rounding (itself if none earlier).

    Mirror-image frames of one vehicle give channels whose mode factors and plants agree to rounding (f1_heave and
    f4_heave): they are tuned once cold, the others warm from that optimum, each then verified at its own models.
    """
    def numbers(ch):
        return [ch.mode.mass_factor, ch.mode.passive_stiffness, ch.mode.load_scale, *ch.plant.parameters]

    def alike(a, b):
        if a.mode is None or b.mode is None or a.mode.scenarios != b.mode.scenarios or len(a.vehicle_modes) != len(b.vehicle_modes):
            return False
        return all(math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-300) for x, y in zip(numbers(a), numbers(b)))

    return [next(j for j in range(i + 1) if j == i or alike(channels[j], channels[i])) for i in range(len(channels))]
