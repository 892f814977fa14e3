"""The one simulation driver of the nonlinear magnets (the module and the 12-module car): input segments, solver fallback, events, budget.

A simulator supplies its right-hand side f(X, u), the Jacobian df/dX and the air gaps of its
magnets, each at a state X and inputs u; :func:`integrate` runs it from X0 through piecewise-linear
inputs, one segment at a time (the inputs have kinks, or jumps, at the breakpoints), and returns
the samples with how the run ended (:class:`Trajectory`):

* rail contact (a gap falls to ``CONTACT`` x z0) and drop (a gap opens to 2 z0) are terminal events; the run ends
  on the located event, the last sample, and says which event fired and for which gap (``Trajectory.event``,
  ``Trajectory.event_gap``);
* a stiff solver with Radau as its fallback: a method that raises (LSODA's dense output can straddle an event it
  cannot bracket on a runaway) or gives up (``status < 0``) hands the segment to the next; when every method
  gives up the run ends there, a failure, with the samples the last one returned;
* a budget of right-hand-side evaluations (:class:`Budget`: a count, never the wall clock), and any model
  failure raised as :class:`RunStopped`, end the run with the segments completed before it, a failure;
* a failure is data (``Trajectory.failure``), never raised out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
import scipy.integrate

from ..model.magnet import CONTACT  # noqa: F401 - the drivers' contact gap (gap / z0), re-exported for the simulators

FALLBACK = "Radau"  # the method that takes over a segment the chosen one fails on


class RunStopped(Exception):
    """The run cannot go on (budget spent, or the model's equations have no solution there): recorded as a failure, never raised out."""


class BudgetExceeded(RunStopped):
    """The evaluation budget of one nonlinear run ran out (recorded as a failure, never raised out)."""


class Budget:
    """A run's budget of right-hand-side evaluations: call it once per evaluation.

    A count, never the wall clock: the same input stops at the same evaluation, with the same verdict, on any
    machine and under any load (the solver's steps depend on the numbers only).
    """

    def __init__(self, max_calls: int):
        if max_calls < 1:
            raise ValueError(f"max_calls must be a positive number of right-hand-side evaluations, not {max_calls}")
        self.max_calls = int(max_calls)
        self.calls = 0
        self.t = 0.0  # time of the latest evaluation: where the solver had got to

    def __call__(self, t: float) -> None:
        self.calls += 1
        self.t = float(t)
        if self.calls > self.max_calls:
            raise BudgetExceeded(f"did not finish in {self.max_calls} right-hand-side evaluations (stopped at t = {t:.6g} s)")


class Segment(NamedTuple):
    """An interval on which the inputs are linear: u(t) = u0 + (t - t0) du, u0 the right limit at t0."""

    t0: float
    t1: float
    u0: np.ndarray
    du: np.ndarray

    def at(self, t: float) -> np.ndarray:
        return self.u0 + (t - self.t0) * self.du


def linear_segments(times, values) -> list[Segment]:
    """The segments of piecewise-linear inputs ``values[k]`` (one column per input) at ``times[k]``."""
    values = np.asarray(values, dtype=float)
    return [Segment(float(times[k]), float(times[k + 1]), values[k], (values[k + 1] - values[k]) / (times[k + 1] - times[k]))
            for k in range(len(times) - 1)]


@dataclass(frozen=True)
class Trajectory:
    """The samples of one run and how it ended: a located event (``crashed``, ``dropped``), a ``failure``, or the horizon."""

    t: np.ndarray = field(repr=False)  # (n,) s
    X: np.ndarray = field(repr=False)  # (n, n_states)
    segment: np.ndarray = field(repr=False)  # (n,) index of the segment each sample was integrated in
    segments: tuple[Segment, ...] = field(repr=False)
    crashed: bool
    dropped: bool
    failure: str  # why the run stopped early without contact or drop ("" if it did not)
    on_event: bool  # the last sample is the located contact or drop
    rhs_calls: int
    event_gap: int | None = None  # the gap (0-based, in ``gaps``' order) whose contact or drop fired; None without one

    @property
    def event(self) -> str:
        """Which terminal event ended the run: "contact", "drop", or "" (the horizon or a failure)."""
        return "contact" if self.crashed else "drop" if self.dropped else ""

    def inputs(self, j: int) -> np.ndarray:
        """Sample j's inputs: right-continuous at the segment ends (a step met at t_i is under the module at t_i),
        except on the located event, which belongs to the segment it stopped in."""
        k = int(self.segment[j])
        if not (self.on_event and j == len(self.t) - 1) and k + 1 < len(self.segments) and self.t[j] >= self.segments[k + 1].t0:
            k += 1
        return self.segments[k].at(self.t[j])

    def signals(self, evaluate: Callable[[np.ndarray, np.ndarray], object]) -> tuple[Trajectory, list]:
        """``evaluate(X, u)`` at every sample, with the trajectory they belong to.

        A :class:`RunStopped` at sample j ends the run there, a failure; when it is the first sample, the start is
        evaluated at rest (the equilibrium, before any input acts) so that a trajectory has at least one sample.
        """
        out = []
        for j in range(len(self.t)):
            try:
                out.append(evaluate(self.X[j], self.inputs(j)))
            except RunStopped as exc:
                if j == 0:
                    out.append(evaluate(self.X[0], np.zeros_like(self.segments[0].u0)))
                    j = 1
                return replace(self, t=self.t[:j], X=self.X[:j], segment=self.segment[:j], failure=self.failure or str(exc),
                               on_event=False), out
        return self, out


def terminal_event(sol) -> tuple[bool, bool, float, np.ndarray]:
    """(crashed, dropped, time, state) of a solve_ivp run stopped by its contact (first) or drop (second) event."""
    crashed, dropped = bool(sol.t_events[0].size), bool(sol.t_events[1].size)
    which = 0 if crashed else 1
    return crashed, dropped, float(sol.t_events[which][0]), sol.y_events[which][0]


#: A state that grew by this factor between the last sample and the solver's last evaluation ran away.
RUNAWAY = 1e3


def _diagnosis(failure: str, t: np.ndarray, X: np.ndarray, finite: np.ndarray, t_last: float, x_last, names) -> str:
    """The failure in the run's own terms: which state left every finite range, or ran away, and when; else that the
    integrator stalled with every state near its last sample. The integrator's own words follow in parentheses."""
    def name(i):
        return names[i] if names else f"state {i}"

    if not finite.all():
        first = int(np.argmin(finite))
        bad = [name(i) for i in np.flatnonzero(~np.isfinite(X[first]))]
        shown = ", ".join(bad[:4]) + (f" and {len(bad) - 4} more" if len(bad) > 4 else "")
        return (f"{shown} left every finite range after t = {t[first - 1] if first else 0.0:.6g} s (the last finite sample; "
                f"the integrator: {failure})")
    if x_last is None or not len(X):
        return failure
    x_last = np.asarray(x_last, dtype=float)
    if not np.all(np.isfinite(x_last)):
        bad = [name(i) for i in np.flatnonzero(~np.isfinite(x_last))]
        return f"{', '.join(bad[:4])} left every finite range by t = {t_last:.6g} s (the integrator: {failure})"
    before = X[-1]
    history = np.abs(X).max(axis=0)  # each state's own size over the samples (its units differ from the others')
    if not np.any(history > 0):
        return f"{failure}; no sample after the start to tell which state ran away"
    growth = np.where(history > 0, np.abs(x_last - before) / np.where(history > 0, history, 1.0), 0.0)
    i = int(np.argmax(growth))
    if growth[i] >= RUNAWAY:
        return (f"{name(i)} ran away: {x_last[i]:.3g} at t = {t_last:.6g} s, from {before[i]:.3g} at t = {t[-1]:.6g} s "
                f"(the integrator: {failure})")
    # No state ran away: the integrator's own words say most, and the states' sizes say what did not happen.
    return f"{failure}; every state finite and within {RUNAWAY:g} times the largest it had been"


def integrate(rhs: Callable, jac: Callable, gaps: Callable, segments, x0: np.ndarray, nominal_gap: float, *, samples: int = 2000,
              max_step: float = 0.02, rtol: float = 1e-7, atol: float = 1e-10, max_calls: int = 200_000,
              method: str = "LSODA", state_names: tuple[str, ...] | None = None) -> Trajectory:
    """Integrate X' = rhs(X, u(t)) from ``x0`` through the input ``segments`` (see the module docstring).

    Parameters
    ----------
    rhs, jac, gaps
        ``rhs(X, u)``, ``jac(X, u)`` (d rhs / dX) and ``gaps(X, u)`` (every magnet's air gap, m; a scalar for one).
    segments
        The :class:`Segment` s, in order, covering [0, horizon].
    nominal_gap
        z0 (one, or one per gap): contact is declared at ``CONTACT`` x z0, a drop at 2 z0.
    samples
        Output samples over the horizon (each segment gets its share, at least 10, its end included).
    max_step, rtol, atol, method
        solve_ivp's settings; ``method`` a stiff-capable one (it gets ``jac``), :data:`FALLBACK` after it.
    max_calls
        Budget of right-hand-side evaluations (:class:`Budget`).
    state_names
        The states' names, for the failure's words: a run whose state ran out of every finite range says which, and
        after when, before the integrator's own message.
    """
    segments = tuple(segments)
    horizon = segments[-1].t1
    z0 = np.asarray(nominal_gap, dtype=float)
    budget = Budget(max_calls)
    current = [segments[0]]  # the segment being integrated: its inputs are exact there (no interpolation per call)

    last_state = [None]  # the state of the latest evaluation: where a failing solver had got to

    def f(t, X):
        budget(t)
        last_state[0] = X
        return rhs(X, current[0].at(t))

    def df(t, X):
        return jac(X, current[0].at(t))

    def contact(t, X):
        # Contact is gap <= 0; it is declared at 1 % of z0, where K I^2 / z^2 is already 10^4 times the preload and
        # nothing can pull the magnet back, but the solver can still resolve the approach.
        # min(gap_i - c z0_i) is exactly min(gap_i) - c z0 for one z0 (subtracting a constant keeps the order).
        return float(np.min(gaps(X, current[0].at(t)) - CONTACT * z0))

    def drop(t, X):
        return float(np.min(2 * z0 - gaps(X, current[0].at(t))))

    contact.terminal, contact.direction = True, -1
    drop.terminal, drop.direction = True, -1
    X = np.asarray(x0, dtype=float)
    ts, Xs, seg_of = [np.array([0.0])], [X[None, :]], [np.array([0])]
    crashed = dropped = on_event = False
    event_gap = None
    failure = ""
    for k, seg in enumerate(segments):
        current[0] = seg
        n_eval = max(10, int(samples * (seg.t1 - seg.t0) / horizon))
        t_eval = np.linspace(seg.t0, seg.t1, n_eval + 1)[1:]
        sol = last = None
        stopped = False
        for solver in dict.fromkeys((method, FALLBACK)):
            try:
                attempt = scipy.integrate.solve_ivp(f, (seg.t0, seg.t1), X, method=solver, jac=df, max_step=max_step, rtol=rtol,
                                                    atol=atol, t_eval=t_eval, events=(contact, drop))
            except ValueError as exc:
                failure, last = f"{solver}: {exc} (stopped at t = {budget.t:.6g} s)", None
                continue
            except RunStopped as exc:
                failure, stopped = str(exc), True
                break
            if attempt.status >= 0:
                sol, failure = attempt, ""
                break
            # The integrator gave up (the magnet's force runs away: K I^2 / z^2 near contact, or the current through zero).
            failure, last = f"{solver}: {attempt.message} (stopped at t = {budget.t:.6g} s)", attempt
        if stopped:
            break
        if sol is None:
            if last is not None:  # what the last method simulated before it gave up: recorded, never a pass
                ts.append(last.t)
                Xs.append(last.y.T)
                seg_of.append(np.full(last.t.size, k))
            break
        if sol.status == 1:
            crashed, dropped, t_end, X_end = terminal_event(sol)
            # whose event: each gap against its own z0, as the events are (the smallest gap is another magnet's
            # where the nominal gaps differ)
            at_event = np.atleast_1d(gaps(X_end, seg.at(t_end)))
            margin = at_event - CONTACT * z0 if crashed else 2 * z0 - at_event
            event_gap = int(np.argmin(np.broadcast_to(margin, at_event.shape)))
            keep = sol.t < t_end  # the run stops on the located event: no sample at or after it
            ts += [sol.t[keep], np.array([t_end])]
            Xs += [sol.y.T[keep], X_end[None, :]]
            seg_of += [np.full(int(keep.sum()), k), np.array([k])]
            on_event = True
            break
        ts.append(sol.t)
        Xs.append(sol.y.T)
        seg_of.append(np.full(sol.t.size, k))
        X = sol.y[:, -1]
    t, Xa, segs = np.concatenate(ts), np.vstack(Xs), np.concatenate(seg_of)
    finite = np.all(np.isfinite(Xa), axis=1)
    if failure:
        failure = _diagnosis(failure, t, Xa, finite, budget.t, last_state[0], state_names)
    on_event = on_event and bool(finite[-1])
    return Trajectory(t[finite], Xa[finite], segs[finite], segments, crashed, dropped, failure, on_event, budget.calls, event_gap)
