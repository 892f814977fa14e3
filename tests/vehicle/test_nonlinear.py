"""The module on the nonlinear magnet: agrees with the exact linear response for small inputs, flags saturation and crashes."""

import numpy as np
import pytest

from maglev_opt.analysis.responses import Scenario, simulate, worksheet_scenarios
from maglev_opt.design.analytic import closed_form_design
from maglev_opt.model.loop_model import loop_model
from maglev_opt.problem import load_problem
from maglev_opt.vehicle import simulate_nonlinear_module
from problems import ROOT

VEHICLE = ROOT / "problems" / "vehicle.toml"


@pytest.fixture(scope="module")
def setup():
    problem = load_problem(VEHICLE)
    model = loop_model(problem)
    p = model.plant
    gains = closed_form_design(p.mass, p.stiffness, p.current_gain, problem.spec.damping, problem.spec.bandwidth).gains.vector
    return problem, model, gains


def run(setup, scenario):
    problem, model, gains = setup
    return simulate_nonlinear_module(model.structure, gains, model.plant, list(model.loop_parameters), scenario, problem.limits.coil_ampere_turns)


# The gust moves the ampere-turns by 2 % of I0, the 0.1 in step the gap by 5 %: the magnet's curvature shows at that order.
@pytest.mark.parametrize("name, rel", [("gust", 0.02), ("step", 0.05)])
def test_small_inputs_match_the_linear_loop(setup, name, rel):
    problem, model, gains = setup
    scenario = worksheet_scenarios(problem)[name]
    nl = run(setup, scenario)
    lin = simulate(model.closed_loop(gains), scenario)
    assert nl.passed and not nl.saturated
    assert nl.peak_gap_error == pytest.approx(abs(lin.peak("gap_error")[1]), rel=rel)
    assert nl.peak_coil_current == pytest.approx(abs(lin.peak("coil_ampere_turns")[1]), rel=rel)
    assert nl.min_gap >= model.plant.gap - nl.peak_gap_error - 1e-12


def test_a_large_step_saturates_the_coil(setup):
    problem, model, gains = setup
    step = Scenario("step", (0.0, 0.5), ((0.0, 0.3 * 0.0254), (0.0, 0.3 * 0.0254)))
    linear_peak = abs(simulate(model.closed_loop(gains), step).peak("coil_ampere_turns")[1])
    assert linear_peak > problem.limits.coil_ampere_turns  # the linear design would ask for more than the coil has
    nl = run(setup, step)
    assert nl.saturated
    assert nl.peak_coil_current == pytest.approx(problem.limits.coil_ampere_turns)


def test_an_overwhelming_gust_is_a_crash(setup):
    """A pull toward the rail of 4 times the magnet's nominal force cannot be held with the coil at its limit."""
    problem, model, gains = setup
    force = 4.0 * model.plant.force
    nl = run(setup, Scenario("pull", (0.0, 1.0), ((force, 0.0), (force, 0.0))))
    assert not nl.passed and nl.saturated
    # Either the contact event fired or the force ran away on the way there; both end before the horizon, gap closing.
    assert nl.crashed or nl.failure
    assert nl.end_time < 1.0 and nl.min_gap < 0.6 * model.plant.gap


@pytest.mark.slow
@pytest.mark.parametrize("name", ["descent", "combined"])
def test_descent_and_combined_pass(setup, name):
    problem, model, gains = setup
    scenario = worksheet_scenarios(problem)[name]
    nl = run(setup, scenario)
    lin = simulate(model.closed_loop(gains), scenario)
    assert nl.passed
    assert nl.peak_gap_error == pytest.approx(abs(lin.peak("gap_error")[1]), rel=0.05)


def test_a_run_that_diverges_says_which_state_ran_away_and_when():
    """x' = x^2 from x = 1 blows up at t = 1: the failure names x and the time, not only the integrator's words."""
    from maglev_opt.vehicle._integrate import integrate, linear_segments

    def rhs(X, u):
        with np.errstate(over="ignore", invalid="ignore"):
            return np.array([X[0] ** 2, 0.0])

    segments = linear_segments([0.0, 0.5, 2.0], np.zeros((3, 1)))
    run = integrate(rhs, lambda X, u: np.array([[2 * X[0], 0.0], [0.0, 0.0]]), lambda X, u: 0.05, segments,
                    np.array([1.0, 0.0]), 0.05, state_names=("x", "v"), max_calls=20_000)
    assert run.failure.startswith("x ran away: ") and "at t = 0.99" in run.failure and "from 2 at t = 0.5 s" in run.failure
    assert "(the integrator: " in run.failure


def test_a_state_that_is_no_longer_finite_is_named():
    from maglev_opt.vehicle._integrate import _diagnosis

    t = np.array([0.0, 0.1, 0.2])
    X = np.array([[0.0, 1.0], [0.5, 2.0], [np.inf, 3.0]])
    text = _diagnosis("Radau: All components of the initial state y0 must be finite.", t, X, np.all(np.isfinite(X), axis=1),
                      0.2, None, ("gap_error", "coil"))
    assert text.startswith("gap_error left every finite range after t = 0.1 s") and "Radau" in text
