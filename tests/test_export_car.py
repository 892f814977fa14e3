"""The exported digital law on the 12-module car (issue #21 item 2): the sampled-data car against independent simulations.

* the car's samples equal a brute-force simulation of the same hybrid system (the analog car integrated by DOP853
  between the samples, the commands held, the delay and every arrival inside a period handled by restarting the
  integrator there) to 1e-9 of each signal's peak, with the delay a whole number of samples and with a fraction;
* with a very high sample rate the passing step's peaks approach the continuous car's (coupled_vehicle, the continuous
  controller, an independent construction of the car's matrices), the difference shrinking with the rate;
* the nonlinear car with the discrete law agrees with the linear sampled car on a small step (small-signal accuracy),
  and its exponential trapezoidal rule agrees with DOP853 on the nonlinear magnets at full size;
* the export's verdict carries the car's per-module limits; the all-channels-at-once run is a named diagnostic.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate

from maglev_opt.analysis.robustness import exact_delay_margins
from maglev_opt.design.digital import digital_law
from maglev_opt.jobs.designs import resolve_design
from maglev_opt.jobs.export import export_study
from maglev_opt.model.loop_model import loop_model
from maglev_opt.model.sampled import VehicleLaw
from maglev_opt.vehicle import (
    DOF_NAMES,
    channel_set,
    coupled_vehicle,
    nonlinear_vehicle_scenarios,
    passing_step,
    sampled_car,
    scaled_scenario,
    simulate_sampled_car,
    vehicle_body,
)
from problems import worksheet

MODAL = ("controller.structure=modal", 'controller.sample_rate="4 kHz"')


def _setup(*overrides, rate=4000.0):
    problem = worksheet(*MODAL, *overrides)
    model = loop_model(problem)
    controller = resolve_design(problem, "analytic")
    gains = [list(g) for g in controller.gains]
    laws = []
    for ch, g in zip(controller.channels, gains):
        found = exact_delay_margins(model, g, ch.plant)
        laws.append(digital_law(problem, g, 1.0 / rate, found[0].crossover_frequency))
    law = VehicleLaw(tuple(laws), controller.measurement, problem.limits.coil_ampere_turns, True)
    body = vehicle_body(problem, model.plant)
    car = sampled_car(model.structure, list(model.loop_parameters), body, rate, problem.section("controller").computation_delay)
    return problem, model, gains, law, body, car, nonlinear_vehicle_scenarios(problem, body)


@pytest.fixture(scope="module")
def setup():
    return _setup()


def _brute_force(car, law, scenario, horizon, nonlinear_force=None):
    """The hybrid car, written again: measure at t_k^-, step the law, hold, integrate the analog car with DOP853 between
    the breakpoints of [t_k, t_k+1) (the delay's split, each arrival), from the same matrices A, B."""
    a = car.car
    n, T, lag = a.n_modules, car.period, car.hold_lag
    arrival, heights = np.asarray(scenario.arrival), np.asarray(scenario.heights)

    def w_at(t, right=True):
        g = np.where((arrival <= t) if right else (arrival < t), heights, 0.0)
        return np.concatenate([[0.0, 0.0], g])

    N = int(math.floor(horizon / T + 1e-9))
    x, state = np.zeros(a.n_states), np.zeros(law.n_channels)
    buffer = [np.zeros(2 * n) for _ in range(lag + 1)]
    out = {"gap_error": [], "coil": [], "sc": [], "coil_command": []}
    for k in range(N + 1):
        t = k * T
        held = buffer[-1]
        w_left = w_at(t, right=False)
        f_left = nonlinear_force(x, held, w_left) if nonlinear_force else np.zeros(n)
        meas = a.Cm @ x + a.Dm_u @ held + a.Dm_w @ w_left + a.Dm_f @ f_left
        y = a.Co @ x + a.Do_u @ held + a.Do_w @ w_at(t)
        for i, key in enumerate(("gap_error", "coil", "sc")):
            out[key].append(y[i * n:(i + 1) * n])
        state_next, coil, sc = law.step(state, meas[0::3], meas[1::3], meas[2::3])
        c = np.concatenate([coil, sc])
        out["coil_command"].append(coil)
        if k == N:
            break
        late = c if lag == 0 else buffer[lag - 1]
        cuts = sorted({t, t + T, *(t + car.split for _ in [0] if car.split > 0), *(s for s in arrival if t < s < t + T)})
        for t0, t1 in zip(cuts[:-1], cuts[1:]):
            u = late if t0 >= t + car.split else held
            w = w_at(t0)

            def rhs(_, z, u=u, w=w):
                f = nonlinear_force(z, u, w) if nonlinear_force else 0.0
                return a.A @ z + a.B_u @ u + a.B_w @ w + (a.B_f @ f if nonlinear_force else 0.0)

            x = scipy.integrate.solve_ivp(rhs, (t0, t1), x, method="DOP853", rtol=1e-12, atol=1e-18).y[:, -1]
        buffer = [c] + buffer[:-1]
        state = np.asarray(state_next, dtype=float)
    return {k: np.array(v) for k, v in out.items()}


def _relative(a, b):
    return float(np.max(np.max(np.abs(a - b), axis=0) / np.max(np.abs(b), axis=0)))


def _compare(r, ref):
    return {key: _relative(getattr(r, key), ref[key]) for key in ("gap_error", "coil", "sc", "coil_command")}


@pytest.mark.slow
def test_sampled_car_equals_a_brute_force_hybrid_simulation(setup):
    problem, model, gains, law, body, car, scenarios = setup
    step = scenarios["step_passing"]
    inside = np.abs(step.arrival / car.period - np.round(step.arrival / car.period)) > 1e-9
    assert inside.sum() >= 8  # most arrivals fall inside a sample period: the split is exercised
    horizon = 0.27  # past the last arrival (0.249 s)
    r = simulate_sampled_car(car, law.step, step, controller_states=4, horizon=horizon)
    errors = _compare(r, _brute_force(car, law, step, horizon))
    assert max(errors.values()) <= 1e-9, errors


@pytest.mark.slow
def test_a_delay_with_a_fraction_of_a_sample_is_split_exactly():
    problem, model, gains, law, body, car, scenarios = _setup('loop.delay="1.1 ms"')
    assert car.split == pytest.approx(1e-4, rel=1e-9) and car.hold_lag == 5
    step = scenarios["step_passing"]
    r = simulate_sampled_car(car, law.step, step, controller_states=4, horizon=0.27)
    errors = _compare(r, _brute_force(car, law, step, 0.27))
    assert max(errors.values()) <= 1e-9, errors


def test_an_arrival_inside_a_period_is_not_moved_to_a_sample(setup):
    """Rounding every arrival to its next sample changes the response: the split is what makes it exact."""
    problem, model, gains, law, body, car, scenarios = setup
    step = scenarios["step_passing"]
    rounded = type(step)(step.name, np.ceil(step.arrival / car.period - 1e-9) * car.period, step.heights, step.horizon)
    a = simulate_sampled_car(car, law.linear().step, step, controller_states=4, horizon=0.27)
    b = simulate_sampled_car(car, law.linear().step, rounded, controller_states=4, horizon=0.27)
    assert _relative(a.coil, b.coil) > 1e-4


def _continuous_car_peaks(problem, model, gains, body, horizon):
    """The continuous car with the delay refined (Pade order 6 in 3 sections): per-module coil and gap error peaks."""
    m = model.with_delay_sections(3, 6)
    W = channel_set(problem).measurement
    car = coupled_vehicle(m.structure, gains, list(model.loop_parameters), body.magnets, body.mass_matrix, body.geometry.axis_rows,
                          body.passive_stiffness, body.passive_damping, body.load_rows, DOF_NAMES, ("Fz", "Fy"), channels=W,
                          passive_rail=body.passive_rail)
    step = nonlinear_vehicle_scenarios(problem, body)["step_passing"]
    r = passing_step(car, step.arrival, step.heights, horizon, samples_per_second=40000.0)
    n = len(step.arrival)
    return np.array([abs(r.peak(f"coil_{i + 1}")[1]) for i in range(n)])


@pytest.mark.slow
def test_a_very_high_sample_rate_approaches_the_continuous_car():
    horizon = 0.3
    peaks = []
    for rate in (20000.0, 80000.0):
        problem, model, gains, law, body, car, scenarios = _setup(f'controller.sample_rate="{rate:g} Hz"', rate=rate)
        r = simulate_sampled_car(car, law.linear().step, scenarios["step_passing"], controller_states=4, horizon=horizon)
        peaks.append(r.peak_coil)
    reference = _continuous_car_peaks(problem, model, gains, body, horizon)
    differences = [float(np.max(np.abs(p - reference) / reference)) for p in peaks]
    # the hold and the computation delay add (c + 1/2) T of delay: the difference is first order in the period
    # (measured 2.73e-2 at 20 kHz, 6.87e-3 at 80 kHz), and its extrapolation to T = 0 is the continuous car's
    assert 3.5 < differences[0] / differences[1] < 4.5, differences
    extrapolated = peaks[1] + (peaks[1] - peaks[0]) / 3
    assert float(np.max(np.abs(extrapolated - reference) / reference)) < 1e-3


def _magnet_force(problem, model, car):
    """The nonlinear magnets' departure from their linearization, from the operating point (written again)."""
    p, n, nd = model.plant, car.car.n_modules, len(DOF_NAMES)
    F_m, z0, I0 = p.force / n, p.gap, p.ampere_turns
    Kz, KIc = car.car.magnet[:, 0], car.car.magnet[:, 1]  # one [Kz, KIc] per module (identical on the worksheet car)

    def force(x, u, w):
        d = car.car.J @ x[:nd] - w[2:]
        coil = x[2 * nd:2 * nd + n]  # the coil lags in this loop
        current = coil + u[n:]
        return F_m * ((I0 + current) / I0 * z0 / (z0 - d)) ** 2 - F_m - (Kz * d + KIc * current)

    return force


@pytest.mark.slow
def test_the_nonlinear_car_agrees_with_the_linear_car_on_a_small_step_and_with_dop853_at_full_size(setup):
    problem, model, gains, law, body, car, scenarios = setup
    small = scaled_scenario(scenarios["step_passing"], 1000.0)
    lin = simulate_sampled_car(car, law.step, small, controller_states=4, horizon=0.5)
    nl = simulate_sampled_car(car, law.step, small, controller_states=4, horizon=0.5, plant=model.plant)
    small_signal = {k: _relative(getattr(nl, k), getattr(lin, k)) for k in ("gap_error", "coil", "sc")}
    assert max(small_signal.values()) <= 2e-3, small_signal
    # ten times the input, about ten times the difference: the magnets' curvature
    ten = simulate_sampled_car(car, law.step, scaled_scenario(scenarios["step_passing"], 100.0), controller_states=4, horizon=0.5,
                               plant=model.plant)
    lin10 = simulate_sampled_car(car, law.step, scaled_scenario(scenarios["step_passing"], 100.0), controller_states=4, horizon=0.5)
    ratio = _relative(ten.coil, lin10.coil) / small_signal["coil"]
    assert 5 < ratio < 20, ratio
    # full size (the closed form saturates its coils there): the exponential trapezoidal rule against DOP853 on the
    # nonlinear magnets, second order in its sub-pieces (measured 2.8e-5 with 4, 6.9e-6 with the default 8)
    full = scenarios["step_passing"]
    ref = _brute_force(car, law, full, 0.27, nonlinear_force=_magnet_force(problem, model, car))
    errors = {m: max(_compare(simulate_sampled_car(car, law.step, full, controller_states=4, horizon=0.27, plant=model.plant,
                                                   substeps=m), ref).values()) for m in (4, 8)}
    assert errors[8] <= 1e-5 and 3 < errors[4] / errors[8] < 5, errors


@pytest.mark.slow
def test_the_exports_verdict_includes_the_cars_per_module_limits(tmp_path):
    short = ('vehicle.horizon="0.1 s"', 'scenarios.descent.horizon="0.1 s"', 'scenarios.step.horizon="0.1 s"',
             'scenarios.gust.horizon="0.1 s"')
    problem = worksheet(*MODAL, *short)
    result = export_study(problem, resolve_design(problem, "analytic"), tmp_path, proofs=False, sweep=False, retune="never")
    car_rows = [r for r in result.limits if r["name"].startswith("car (")]
    assert {r["car_model"] for r in car_rows} == {"linear", "nonlinear"}
    assert {r["scenario"] for r in car_rows} == {"gust", "descent", "lateral_gust", "step_passing"}
    # the modal closed form draws 21.6 kA-turn on the passing step (continuous car): the coil limit is broken there
    coil = [r for r in car_rows if "coil" in r["name"] and r["scenario"] == "step_passing"]
    assert coil and not any(r["satisfied"] for r in coil) and not result.limits_met  # (proofs not run here)
    entry = result.car["scenarios"]["step_passing"]["linear"]
    assert len(entry["peak_coil_current"]) == 12 and entry["saturated"]
    assert result.car["delay_model"].startswith("exact")
    # the channel-coordinate run: a diagnostic, named so, not a limit row
    assert result.diagnostics["all_channels_at_once"]["name"] == "diagnostic: all channels at once"
    assert not result.scenarios
    assert result.anti_windup["plant"].startswith("the car's 12 nonlinear magnets")
    runs = result.anti_windup["runs"]
    assert runs["anti_windup"]["samples_at_or_beyond_limit"] > 0
    # scaled on the linear car to twice the limit; the nonlinear car's unsaturated command is near it (29.07 kA-turn
    # for 30 measured on the tuned 4 kHz design)
    assert runs["unsaturated"]["peak_coil_command"] == pytest.approx(2 * problem.limits.coil_ampere_turns, rel=0.1) \
        or result.anti_windup["scenario"]["scale"] == 1.0
    assert runs["no_anti_windup"]["peak_sc_current"] > runs["anti_windup"]["peak_sc_current"]


def test_a_decentralized_law_is_twelve_copies(setup):
    problem, model, gains, law, body, car, scenarios = setup
    one = law.loops[0]
    many = VehicleLaw((one,) * 12, channel_set(worksheet('controller.structure="decentralized"')).measurement, one.coil_limit, True)
    assert many.n_channels == 12 and np.array_equal(many.rows, np.eye(12)) and many.module_law == one
    state, g = np.zeros(12), np.linspace(-1e-3, 1e-3, 12)
    _, coil, sc = many.step(state, g, 0 * g, 0 * g)
    for i in range(12):
        _, c1, s1 = one.step(0.0, (g[i], 0.0, 0.0))
        assert coil[i] == pytest.approx(c1, rel=1e-15) and sc[i] == pytest.approx(s1, rel=1e-15)


@pytest.mark.slow
@pytest.mark.skipif(__import__("shutil").which("cc") is None, reason="needs a C compiler (cc) for the host build")
def test_the_compiled_c_flies_the_car_as_the_python_law_does(setup, tmp_path):
    """The C in the loop of both cars on the passing step (issue #21 item 2): the compiled double step against the
    Python law, on the linear sampled-data car and on the 12 nonlinear magnets, sample by sample."""
    from maglev_opt.codegen import HOST_TOLERANCE, generate_step
    from maglev_opt.jobs.export_car import FlownCar, car_host_proof

    problem, model, gains, law, body, car, scenarios = setup
    generate_step(law, tmp_path / "c" / "double", "double")
    proof = car_host_proof(FlownCar(car, scenarios, model.plant), law, tmp_path / "c", tmp_path / "build")
    assert proof["steps"] > 100 and proof["scenario"] == "step_passing"
    assert proof["double_vs_python"] <= HOST_TOLERANCE and proof["nonlinear_double_vs_python"] <= HOST_TOLERANCE
    assert proof["max_relative_error"] == max(proof["double_vs_python"], proof["nonlinear_double_vs_python"])
    assert proof["oracle_equal"]
