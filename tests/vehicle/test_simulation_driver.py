"""The one simulation driver (vehicle/_integrate.py): the module and the 12-module car end a run the same way.

Each behaviour is checked on both simulators: the run ends on its located event (no sample at or after it), an
exhausted budget is a failure with the segments completed before it, a method that gives up hands its segment to
Radau, and a segment every method gives up on is a failure with what the last one simulated.
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.integrate

from maglev_opt.analysis.responses import Scenario
from maglev_opt.design.analytic import closed_form_design
from maglev_opt.model.loop_model import loop_model
from maglev_opt.vehicle import CONTACT, nonlinear_vehicle_scenarios, simulate_nonlinear_module, simulate_nonlinear_vehicle, vehicle_body
from maglev_opt.vehicle._integrate import Budget, BudgetExceeded, Segment, integrate
from problems import INCH, worksheet

SOLVE_IVP = scipy.integrate.solve_ivp


@pytest.fixture(scope="module")
def setup():
    problem = worksheet()
    model = loop_model(problem)
    p = model.plant
    gains = closed_form_design(p.mass, p.stiffness, p.current_gain, problem.spec.damping, problem.spec.bandwidth).gains.vector
    return problem, model, gains, vehicle_body(problem, p)


def module(setup, scenario, **kw):
    problem, model, gains, _ = setup
    return simulate_nonlinear_module(model.structure, gains, model.plant, list(model.loop_parameters), scenario,
                                     problem.limits.coil_ampere_turns, **kw)


def car(setup, scenario, **kw):
    problem, model, gains, body = setup
    return simulate_nonlinear_vehicle(model.structure, gains, model.plant, list(model.loop_parameters), body, scenario,
                                      problem.limits.coil_ampere_turns, **kw)


SIMULATORS = {"module": module, "car": car}


def ramp(setup, which: str, force_factor: float, horizon: float = 0.1) -> Scenario:
    """An upward pull of force_factor x F0 ramped in over the first half of the horizon (two segments)."""
    F0 = setup[1].plant.force
    row = (lambda F: (F, 0.0)) if which == "module" else (lambda F: (F, 0.0) + (0.0,) * 12)
    return Scenario("pull", (0.0, horizon / 2, horizon), (row(0.0), row(force_factor * F0), row(force_factor * F0)))


def crash(setup, which: str):
    """A run that reaches rail contact: 4 F0 pulling the module to the rail, a 1 in step under the decentralized car."""
    if which == "module":
        return Scenario("pull", (0.0, 1.0), ((4.0 * setup[1].plant.force, 0.0),) * 2)
    problem, _, _, body = setup
    sc = nonlinear_vehicle_scenarios(problem, body)["step_passing"]
    return dataclasses.replace(sc, heights=np.full(12, INCH * math.cos(problem.section("vehicle").cant_angle)))


def min_gap_per_sample(r) -> np.ndarray:
    return r.gap if r.gap.ndim == 1 else r.gap.min(axis=1)


def same_run(a, b, skip=("rhs_calls", "wall_time_s")) -> bool:
    da, db = ({k: v for k, v in r.to_dict().items() if k not in skip} for r in (a, b))
    return da == db and all(np.array_equal(getattr(a, n), getattr(b, n)) for n in ("t", "gap", "coil"))


@pytest.mark.parametrize("which", SIMULATORS)
def test_a_run_ends_on_its_located_event(setup, which):
    r = SIMULATORS[which](setup, crash(setup, which))
    z0 = setup[1].plant.gap
    assert r.crashed and not r.dropped and not r.passed and r.failure == ""
    assert np.all(np.diff(r.t) > 0) and r.t[-1] == r.end_time  # no sample at or after the event
    gaps = min_gap_per_sample(r)
    assert gaps[-1] == 0.0  # the event sample, on the rail
    assert np.all(gaps[:-1] > CONTACT * z0 * (1 - 1e-6))


@pytest.mark.parametrize("which", SIMULATORS)
def test_samples_a_solver_reports_at_or_after_the_event_are_dropped(setup, which, monkeypatch):
    """A solver that also returned samples at and after the located event (scipy returns none after it; a t_eval
    point can fall on it): the driver keeps the run up to the event only, so the result is unchanged."""
    reference = SIMULATORS[which](setup, crash(setup, which))

    def with_late_samples(*args, **kw):
        sol = SOLVE_IVP(*args, **kw)
        if sol.status == 1:
            which_event = 0 if sol.t_events[0].size else 1
            t_end, X_end = sol.t_events[which_event][0], sol.y_events[which_event][0]
            sol.t = np.concatenate([sol.t, [t_end, t_end + 1e-4]])
            sol.y = np.hstack([sol.y, X_end[:, None], X_end[:, None]])
        return sol

    monkeypatch.setattr(scipy.integrate, "solve_ivp", with_late_samples)
    assert same_run(SIMULATORS[which](setup, crash(setup, which)), reference)


@pytest.mark.parametrize("which", SIMULATORS)
def test_an_exhausted_budget_is_a_failure_with_the_segments_completed(setup, which):
    scenario = ramp(setup, which, 0.5)
    full = SIMULATORS[which](setup, scenario)
    assert full.passed
    # 20 evaluations stop in the first segment; the second budget in the second (measured: the module's first
    # segment takes 400-800 evaluations of its 800+; the car's 409 of 622).
    for calls, completed in ((20, 0.0), ({"module": 800, "car": 500}[which], scenario.times[1])):
        r = SIMULATORS[which](setup, scenario, max_calls=calls)
        assert not r.passed and not r.crashed and not r.dropped
        assert f"did not finish in {calls} right-hand-side evaluations" in r.failure
        assert r.end_time == completed  # the last completed segment's end (0: none completed, the start only)
        n = len(r.t)
        assert np.array_equal(r.t, full.t[:n]) and np.array_equal(r.gap, full.gap[:n])  # what was simulated, unchanged


def _giving_up(methods: tuple[str, ...]):
    """solve_ivp whose ``methods`` give up half-way through every segment (status -1, the samples before it kept)."""

    def solve(fun, span, y0, method="RK45", **kw):
        sol = SOLVE_IVP(fun, span, y0, method=method, **kw)
        if method not in methods:
            return sol
        half = sol.t.size // 2
        return SimpleNamespace(t=sol.t[:half], y=sol.y[:, :half], status=-1, message=f"{method} gave up (test)",
                               t_events=sol.t_events, y_events=sol.y_events)

    return solve


@pytest.mark.parametrize("which", SIMULATORS)
def test_a_method_that_gives_up_hands_its_segment_to_radau(setup, which, monkeypatch):
    scenario = ramp(setup, which, 0.5)
    radau = SIMULATORS[which](setup, scenario, method="Radau")
    monkeypatch.setattr(scipy.integrate, "solve_ivp", _giving_up(("LSODA",)))
    r = SIMULATORS[which](setup, scenario)
    assert r.passed and r.failure == ""
    assert same_run(r, radau)  # every segment Radau's, from the same states


@pytest.mark.parametrize("which", SIMULATORS)
def test_a_segment_every_method_gives_up_on_is_a_failure_with_what_was_simulated(setup, which, monkeypatch):
    scenario = ramp(setup, which, 0.5)
    monkeypatch.setattr(scipy.integrate, "solve_ivp", _giving_up(("LSODA", "Radau")))
    r = SIMULATORS[which](setup, scenario)
    assert not r.passed and not r.crashed and not r.dropped
    assert r.failure.startswith("Radau: Radau gave up (test) (stopped at t = ")
    assert 0.0 < r.end_time < scenario.times[1] and len(r.t) > 1  # Radau's samples of the first segment, before it gave up


def test_the_driver_alone():
    """X' = 1 from X = 0 with gap z0 - X: contact at X = (1 - CONTACT) z0, located exactly, the last sample; the budget
    counts right-hand-side evaluations only."""
    z0 = 1.0
    segments = [Segment(0.0, 0.5, np.zeros(1), np.zeros(1)), Segment(0.5, 2.0, np.zeros(1), np.zeros(1))]
    run = integrate(lambda X, u: np.ones(1), lambda X, u: np.zeros((1, 1)), lambda X, u: z0 - X[0], segments, np.zeros(1), z0,
                    samples=20)
    assert run.crashed and run.on_event and not run.dropped and run.failure == ""
    assert run.t[-1] == pytest.approx(1 - CONTACT, abs=1e-9) and np.all(np.diff(run.t) > 0)
    assert list(run.segment[[0, -1]]) == [0, 1]
    assert run.inputs(len(run.t) - 1).shape == (1,)
    stopped = integrate(lambda X, u: np.ones(1), lambda X, u: np.zeros((1, 1)), lambda X, u: z0 - X[0], segments, np.zeros(1), z0,
                        samples=20, max_calls=5)
    assert stopped.rhs_calls == 6 and "5 right-hand-side evaluations" in stopped.failure and not stopped.crashed
    assert list(stopped.t) == [0.0]
    with pytest.raises(BudgetExceeded):
        b = Budget(1)
        b(0.0)
        b(0.1)
