"""The vehicle on the worksheet's loop dynamics (coil lag, delay, sensors): instability as data, the blockwise certificate."""

import time

import numpy as np
import pytest

from maglev_opt.analysis.responses import worksheet_scenarios
from maglev_opt.certify import certify_decay_rate
from maglev_opt.model.loop_model import loop_model
from maglev_opt.problem import load_problem
from maglev_opt.vehicle import canted_geometry, force_free_split, quotient, simulate_nonlinear_module, worksheet_layout
from problems import WORKSHEET, module_study

TUNED = [4.37e-5, 0.01322, 569.6, 8.72e6]  # a tuned-like design (SI) with a much faster module loop
WORKSHEET_INERTIA = ['vehicle.pitch_inertia="882500 slug*ft**2"', 'vehicle.yaw_inertia="882500 slug*ft**2"']
FAST_LOOP = ['loop.coil_time_constant="0.2 ms"', 'loop.delay="0.1 ms"', 'loop.sensor_bandwidth="5000 Hz"']


def test_closed_form_is_unstable_in_pitch_on_the_worksheet_loop():
    """With the worksheet's inertia (slip 6 kept) the modules' share of pitch is ~3.6 times lighter than the mass they were designed for."""
    study = module_study(load_problem(WORKSHEET, WORKSHEET_INERTIA), monte_carlo=False, nonlinear_scenarios=())
    st = study.stability
    assert study.vehicle.A.shape == (70, 70) and st["states"] == 62
    assert not st["stable"] and st["dominant_motion"] == "theta" and st["mode_energy_shares"]["theta"] > 0.99
    assert st["offending_eigenvalue"]["re"] == pytest.approx(study.vehicle.spectral_abscissa, rel=1e-9)
    assert study.responses == {} and study.motions == {} and "vehicle_heave_in_unison" not in study.ride
    assert not study.certificate["certified"] and study.failures


@pytest.fixture(scope="module")
def fast_loop():
    return module_study(load_problem(WORKSHEET, FAST_LOOP), TUNED, monte_carlo=False, nonlinear_scenarios=())


def test_blockwise_certificate_of_the_70_state_loop(fast_loop):
    cert = fast_loop.certificate
    assert cert["certified"] and cert["quotient_states"] == 62
    blocks = list(cert["blocks"].values())
    assert [b["states"] for b in blocks] == [30] + [4] * 8 and all(b["certified"] for b in blocks)
    assert cert["coupling_bound"] < cert["tolerated_coupling"]
    assert cert["decay_rate"] == min(b["decay_rate"] for b in blocks)
    assert cert["decay_rate"] <= -fast_loop.stability["spectral_abscissa"] * (1 + 1e-9)
    print(f"\nblockwise certificate: {cert['time_s']:.2f} s, exact checks {cert['exact_check_time_s']:.2f} s")


@pytest.mark.slow
def test_blockwise_agrees_with_the_whole_quotient(fast_loop):
    """The unstructured certificate of the same 62-state quotient: the same decay rate, several times slower."""
    veh = fast_loop.problem.section("vehicle")
    geo = canted_geometry(worksheet_layout(veh.front_arm, veh.middle_arm, veh.inner_arm), veh.cant_angle, veh.half_width)
    q = quotient(fast_loop.vehicle, force_free_split(geo.axis_rows, 10, fast_loop.model.structure.n_states - 2))
    started = time.perf_counter()
    whole = certify_decay_rate(q.A)
    assert whole.certified
    assert whole.decay_rate == pytest.approx(fast_loop.certificate["decay_rate"], rel=1e-6)
    print(f"\nwhole-quotient certificate: {time.perf_counter() - started:.2f} s")


def test_tuned_gains_crash_on_the_step_as_data():
    problem = load_problem(WORKSHEET)
    model = loop_model(problem)
    step = worksheet_scenarios(problem)["step"]
    # A crash ends the simulation early (end_time < horizon); the call budget is tested below, not the wall clock.
    r = simulate_nonlinear_module(model.structure, TUNED, model.plant, list(model.loop_parameters), step, problem.limits.coil_ampere_turns)
    assert r.crashed and not r.passed and r.saturated and r.min_gap == 0.0 and r.end_time < step.horizon


def test_budget_exhaustion_is_a_failure_not_a_hang():
    problem = load_problem(WORKSHEET)
    model = loop_model(problem)
    descent = worksheet_scenarios(problem)["descent"]
    r = simulate_nonlinear_module(model.structure, TUNED, model.plant, list(model.loop_parameters), descent,
                                  problem.limits.coil_ampere_turns, max_calls=200)
    assert not r.passed and "did not finish in 200" in r.failure and not r.crashed
    assert np.all(np.isfinite(r.gap))
