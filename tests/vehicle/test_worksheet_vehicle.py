"""The worksheet's vehicle (eq. 29-32, Fig. 8) composed from the one module description."""

import math

import numpy as np
import pytest

from maglev_opt.analysis.responses import simulate, worksheet_scenarios
from maglev_opt.design.analytic import closed_form_design
from maglev_opt.model.loop_model import loop_model
from maglev_opt.problem import load_problem
from maglev_opt.vehicle import body_inertia, worksheet_layout, worksheet_vehicle
from problems import FT, INCH, LBF, SLUG, WORKSHEET, module_study


@pytest.fixture(scope="module")
def faithful():
    problem = load_problem(WORKSHEET, ['model.mode="worksheet"'])
    model = loop_model(problem)
    p = model.plant
    gains = closed_form_design(p.mass, p.stiffness, p.current_gain, problem.spec.damping, problem.spec.bandwidth).gains.vector
    veh = problem.section("vehicle")
    inertia = body_inertia(veh, p.mass, problem.mode)
    body = [p.mass, inertia.pitch, inertia.yaw, veh.cant_angle, veh.worksheet_pitch_cant_angle, veh.worksheet_rail_stiffness]
    layout = worksheet_layout(veh.front_arm, veh.middle_arm, veh.inner_arm)
    system, coeff, cross = worksheet_vehicle(model.structure, gains, p.parameters, [0, 0, 0], body, layout)
    return problem, model, gains, system, coeff, cross


def test_heave_and_sway_coefficients(faithful):
    *_, coeff, _ = faithful
    np.testing.assert_allclose(coeff[0] / SLUG, 286.1912455, rtol=1e-9)  # eq. 29
    np.testing.assert_allclose(coeff[1] / SLUG, [(-1) ** i * 200.3932674 for i in range(1, 13)], rtol=1e-9)  # eq. 30


def test_pitch_and_yaw_coefficients(faithful):
    *_, coeff, cross = faithful
    pitch = np.array([-16227.04362, -16227.04362, -3296.923148, -3296.923148, -1648.461574, -1648.461574])
    np.testing.assert_allclose(coeff[2] / (SLUG * FT), np.concatenate([pitch, -pitch]), rtol=1e-9)  # eq. 31
    yaw = np.array([11362.29826, -11362.29826, 2308.530440, -2308.530440, 1154.265220, -1154.265220])
    np.testing.assert_allclose(coeff[3] / (SLUG * FT), np.concatenate([yaw, -yaw[::-1]]), rtol=1e-9)  # eq. 32
    np.testing.assert_allclose(cross / (LBF * FT), [[-13523.1120, -17945.77574], [-9468.984961, -13523.1120]], rtol=1e-9)


def test_body_rows_are_the_module_accelerations(faithful):
    """The heave acceleration row of A equals the sum of the modules' acceleration rows times (m/n) cos 35 / m."""
    problem, model, gains, system, coeff, _ = faithful
    module = model.closed_loop(gains)
    n = model.structure.n_states
    row = system.state_names.index("dz")
    acc = module.C[module.output_names.index("acceleration")]
    expected = np.concatenate([acc * coeff[0, i] / model.plant.mass for i in range(12)])
    np.testing.assert_allclose(system.A[row, :12 * n], expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())


def test_figure_8_heave_peak(faithful):
    """About 0.003 in: cos 35 times the module's own 0.0038 in (slip 1 kept)."""
    problem, model, gains, system, *_ = faithful
    gust = worksheet_scenarios(problem)["gust"]
    module_peak = abs(simulate(model.closed_loop(gains), gust).peak("gap_error")[1])
    assert module_peak / INCH == pytest.approx(0.0038, abs=5e-5)
    study = module_study(problem, gains, monte_carlo=False, nonlinear_scenarios=())
    heave = study.motions["gust"]["z"]["peak"]
    assert heave / INCH == pytest.approx(0.003, abs=2e-4)
    assert heave == pytest.approx(math.cos(math.radians(35)) * module_peak, rel=1e-6)
    # The gust is symmetric: no sway, pitch or yaw.
    assert study.motions["gust"]["y"]["peak"] < 1e-9 * heave


def test_worksheet_vehicle_is_not_certified(faithful):
    """Heave and sway are free double integrators and pitch/yaw undamped in eq. 29-32: never certified."""
    problem, model, gains, *_ = faithful
    study = module_study(problem, gains, monte_carlo=False, nonlinear_scenarios=())
    assert study.certificate["certified"] is False
