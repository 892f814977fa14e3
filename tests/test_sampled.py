"""The sampled-data loop against independent answers: scipy's ZOH, an ODE solver, the DTFT of a simulated loop,
the continuous loop's own matrices, whole-sample delays and gain changes that must (de)stabilize."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.signal

from maglev_opt.analysis.responses import worksheet_scenarios
from maglev_opt.analysis.robustness import discrete_frequency_response, discrete_margins, margins
from maglev_opt.analysis.sampled import inter_sample, simulate_sampled
from maglev_opt.codegen import step_function
from maglev_opt.design.digital import euler_law, tustin_law
from maglev_opt.errors import ProblemError
from maglev_opt.jobs.analytic import analytic_study
from maglev_opt.model.closed_loop import LoopStructure, evaluate
from maglev_opt.model.loop_model import loop_model
from maglev_opt.model.sampled import ControlLaw, analog_plant_function, sampled_loop
from problems import worksheet

FS = 4000.0


@pytest.fixture(scope="module")
def setup():
    problem = worksheet()
    model = loop_model(problem)
    gains = analytic_study(problem).design.gains.vector
    wc = margins(model.loop_gain(gains)).crossover_frequency
    loop = sampled_loop(model, FS, 1)
    law = tustin_law(gains, loop.period, wc, problem.limits.coil_ampere_turns)
    return problem, model, gains, wc, loop, law


def test_controller_section_defaults_and_errors():
    ctrl = worksheet().section("controller")
    assert ctrl.sample_rate == pytest.approx(2 * math.pi * 4000.0, rel=1e-15)
    assert ctrl.computation_delay == 1 and ctrl.anti_windup == "back_calculation"
    with pytest.raises(ProblemError, match="controller.computation_delay"):
        worksheet("controller.computation_delay=-1")
    with pytest.raises(ProblemError, match="controller.sample_rate"):
        worksheet('controller.sample_rate="0 Hz"')


def test_zoh_equals_scipy_cont2discrete(setup):
    _, model, _, _, _, _ = setup
    loop = sampled_loop(model, FS, 1)
    Ad, Bd, *_ = scipy.signal.cont2discrete((loop.A, loop.B, np.eye(loop.n_analog), np.zeros((loop.n_analog, 4))), loop.period, "zoh")
    # The 1 ms delay is 4 whole samples at 4 kHz: no split, so the late Gamma is the whole period's.
    assert loop.split == 0.0 and loop.hold_lag == 1 + 4
    np.testing.assert_allclose(loop.Phi, Ad, rtol=1e-9, atol=1e-12 * np.abs(Ad).max())
    for j in range(2):
        np.testing.assert_allclose(loop.Gamma_late[:, j], Bd[:, j], rtol=1e-9, atol=1e-9 * np.abs(Bd[:, j]).max())


def test_fractional_delay_split_equals_an_ode_solver(setup):
    _, model, _, _, _, _ = setup
    loop = sampled_loop(model, 2600.0, 0)
    assert 0 < loop.split < loop.period and loop.hold_lag == 2
    x0 = np.linspace(1e-4, 2e-4, loop.n_analog)
    early, late, w, s = np.array([900.0, -40.0]), np.array([-300.0, 70.0]), np.array([2000.0, 1e-3]), np.array([5e4, 0.2])

    def rhs(t, x):
        u = early if t < loop.split else late
        return loop.A @ x + loop.B @ np.concatenate([u, w + s * t])

    x = x0
    for t0, t1 in ((0.0, loop.split), (loop.split, loop.period)):
        x = scipy.integrate.solve_ivp(rhs, (t0, t1), x, method="DOP853", rtol=1e-12, atol=1e-18).y[:, -1]
    exact = loop.advance(x0, early, late, w, s)
    np.testing.assert_allclose(exact, x, rtol=1e-8, atol=1e-10 * np.abs(x).max())


def test_analog_side_closed_by_the_continuous_controller_is_the_continuous_loop(setup):
    """The sampled model's analog matrices and the one closed-loop description agree (no delay: no Pade states)."""
    _, model, gains, _, _, _ = setup
    Ka, Kv, Ki, Kf = gains
    structure = LoopStructure.physics(model.loop_parameters[0], model.loop_parameters[1], 0.0)
    loop_params = [model.loop_parameters[0], model.loop_parameters[1], 0.0]
    A, B, Cm, Dm, *_ = (np.array(M, dtype=float) for M in analog_plant_function(structure)(model.plant.parameters, loop_params))
    n = A.shape[0]
    M = np.array([1.0, -Kv, -Ka])
    assert np.all(Dm[:, :2] == 0)  # filtered sensors: no feedthrough from the commands
    # states [analog, x3]: coil_command = Kf e, sc_command = Kf x3, x3' = Ki e
    Acl = np.zeros((n + 1, n + 1))
    e_row = M @ Cm
    Acl[:n, :n] = A + np.outer(B[:, 0], Kf * e_row)
    Acl[:n, n] = B[:, 1] * Kf
    Acl[n, :n] = Ki * e_row
    reference = evaluate(structure, gains, model.plant.parameters, loop_params).poles
    mine = np.linalg.eigvals(Acl)
    # the per-sensor filters add two copies of the filter pole that the combined filter does not have
    w = model.loop_parameters[1]
    extra = [-w, -w]
    expected = np.sort_complex(np.concatenate([reference, extra]))
    np.testing.assert_allclose(np.sort_complex(mine), expected, rtol=1e-7)


def test_discrete_closed_loop_matrices_equal_the_stepped_loop(setup):
    problem, _, _, _, loop, law = setup
    scenario = worksheet_scenarios(problem)["gust"]
    r = simulate_sampled(loop, law.linear(), scenario, horizon=0.05)
    cl = loop.closed_loop(law)
    Bs = loop.closed_loop_slopes(law)
    z = np.zeros(cl.A.shape[0])
    y = []
    for k in range(len(r.t)):
        y.append(cl.C @ z + cl.D @ r.inputs[k])
        if k + 1 < len(r.t):
            z = cl.A @ z + cl.B @ r.inputs[k] + Bs @ r.slopes[k]
    y = np.array(y)
    for j in range(y.shape[1]):
        np.testing.assert_allclose(y[:, j], r.y[:, j], rtol=1e-9, atol=1e-9 * np.abs(r.y[:, j]).max())


def test_discrete_sensitivity_equals_the_dtft_of_the_simulated_loop(setup):
    """S(e^{jwT}) = 1/(1 + L) from the matrices against the DTFT of an impulse added to the controller's error."""
    _, _, _, _, loop, law = setup
    steps, lag = 6000, loop.hold_lag
    x, x3, buffer = np.zeros(loop.n_analog), 0.0, [np.zeros(2) for _ in range(lag + 1)]
    M = np.array([1.0, -law.Kv, -law.Ka])
    used = np.empty(steps)
    for k in range(steps):
        e = (1.0 if k == 0 else 0.0) + M @ loop.measure(x, buffer[-1], np.zeros(2))
        used[k] = e
        c = np.array([law.Kf * e, law.Kf * (x3 + law.feedthrough * e)])
        x3 += law.increment * e
        late = c if lag == 0 else buffer[lag - 1]
        x = loop.advance(x, buffer[-1], late, np.zeros(2), np.zeros(2))
        buffer = [c] + buffer[:-1]
    assert abs(used[-1]) < 1e-12  # decayed: the DTFT of the finite record is the whole one
    omega = np.array([30.0, 300.0, 716.0, 1500.0, 5000.0, 12000.0])
    dtft = np.array([np.sum(used * np.exp(-1j * w * loop.period * np.arange(steps))) for w in omega])
    S = 1.0 / (1.0 + discrete_frequency_response(loop.loop_gain(law), omega))
    np.testing.assert_allclose(dtft, S, rtol=1e-8)


def test_discrete_margins_are_what_destabilizes_the_loop(setup):
    problem, model, gains, wc, loop, law = setup
    r = discrete_margins(loop.loop_gain(law))
    assert loop.closed_loop(law).spectral_radius < 1
    # gain margin: Kf (both commands) scaled just inside / outside
    for factor, stable in ((r.gain_margin_upper * (1 - 1e-4), True), (r.gain_margin_upper * (1 + 1e-4), False)):
        scaled = ControlLaw(law.Ka, law.Kv, law.Ki, law.Kf * factor, law.increment, law.feedthrough)
        assert (loop.closed_loop(scaled).spectral_radius < 1) is stable
    # delay margin: whole extra samples of computation delay below / above it
    below, above = math.floor(r.delay_margin / loop.period), math.ceil(r.delay_margin / loop.period)
    assert below < above
    assert sampled_loop(model, FS, 1 + below).closed_loop(law).spectral_radius < 1
    assert sampled_loop(model, FS, 1 + above).closed_loop(law).spectral_radius > 1
    # Ms is the peak of |S| on a dense grid (never below a grid value)
    omega = np.linspace(1.0, math.pi / loop.period, 20000)
    S = np.abs(1.0 / (1.0 + discrete_frequency_response(loop.loop_gain(law), omega)))
    assert S.max() <= r.Ms * (1 + 1e-9) and r.Ms <= S.max() * (1 + 1e-3)


def test_phase_lost_to_sampling_is_the_hold_and_computation_delay(setup):
    """At a high rate the loss approaches w_c (T/2 + T): half a sample of hold and one of computation."""
    _, model, gains, _, _, _ = setup
    tuned = [6.534223824923685e-05, 0.016166909197399094, 567.2013501394695, 4588638.477064946]
    cont = margins(model.loop_gain(tuned))
    fs = 10000.0
    loop = sampled_loop(model, fs, 1)
    disc = discrete_margins(loop.loop_gain(tustin_law(tuned, loop.period, cont.crossover_frequency)))
    expected = cont.phase_margin - cont.crossover_frequency * 1.5 / fs
    assert math.degrees(abs(disc.phase_margin - expected)) < 0.1


def test_tustin_prewarped_integrator_is_exact_at_the_crossover():
    T, w0, Ki = 1 / 2000.0, 700.0, 30.0
    law = tustin_law([0, 0, Ki, 1.0], T, w0)
    z = np.exp(1j * w0 * T)
    # x3 increments by `increment` e, sc adds `feedthrough` e: Ki T'/2 (z+1)/(z-1)
    discrete = law.feedthrough + law.increment / (z - 1)
    assert discrete == pytest.approx(Ki / (1j * w0), rel=1e-12)
    assert euler_law([0, 0, Ki, 1.0], T).increment == Ki * T


def test_casadi_step_equals_the_python_law(setup):
    _, _, _, _, _, law = setup
    f = step_function(law)
    for meas, x3 in (((1e-3, 0.02, -0.5), 1e-4), ((5e-3, 0.0, 3.0), -2e-3), ((-4e-3, -0.1, 1.0), 0.0)):
        ours = law.step(x3, meas)
        theirs = [float(v) for v in f(x3, meas)]
        assert list(ours) == theirs  # the same operations in the same order: bit-identical in double


def test_inter_sample_check(setup):
    problem, _, _, _, loop, law = setup
    # the whole second: the open-loop magnet (+28 rad/s) would amplify rounding 1e12-fold in a run that never re-anchors
    r = simulate_sampled(loop, law, worksheet_scenarios(problem)["step"])
    assert r.t[-1] == pytest.approx(1.0)
    check = inter_sample(loop, r)
    assert check.sample_mismatch < 1e-9
    assert check.peak_gap_fine >= check.peak_gap_samples
    assert 0 <= check.gap_excess < 0.01


def test_anti_windup_on_the_saturating_step(setup):
    problem, _, _, _, loop, law = setup
    scenarios = worksheet_scenarios(problem)
    with_aw = simulate_sampled(loop, law, scenarios["step"], horizon=0.3)
    without = simulate_sampled(loop, ControlLaw(**{**law.to_dict(), "anti_windup": False}), scenarios["step"], horizon=0.3)
    assert np.max(np.abs(with_aw.commands[:, 0])) == law.coil_limit  # the coil saturates
    assert np.max(np.abs(without.output("sc_ampere_turns"))) > 1.2 * np.max(np.abs(with_aw.output("sc_ampere_turns")))
    overshoot = [float(-np.min(r.output("gap_error"))) for r in (with_aw, without)]  # the step is +: overshoot is below 0
    assert overshoot[1] > 1.5 * overshoot[0] > 0
    # without saturation the two laws are the same law
    gust_a = simulate_sampled(loop, law, scenarios["gust"], horizon=0.05)
    gust_b = simulate_sampled(loop, ControlLaw(**{**law.to_dict(), "anti_windup": False}), scenarios["gust"], horizon=0.05)
    assert np.array_equal(gust_a.y, gust_b.y)


def test_linear_outputs_by_matrix_powers_equal_the_stepped_loop(setup):
    from maglev_opt.analysis.sampled import linear_sampled_outputs

    problem, _, _, _, loop, law = setup
    scenario = worksheet_scenarios(problem)["combined"]
    stepped = simulate_sampled(loop, law.linear(), scenario, horizon=0.2)
    fast = linear_sampled_outputs(loop, law, scenario, horizon=0.2)
    for j in range(4):
        np.testing.assert_allclose(fast[:, j], stepped.y[:, j], rtol=1e-9, atol=1e-9 * np.abs(stepped.y[:, j]).max())


def test_nonlinear_magnet_departs_from_the_linear_loop_to_second_order():
    """A tiny step: the nonlinear hybrid loop equals the exact linear one up to a difference that grows as the step squared."""
    diffs = []
    for height in (1e-6, 2e-6):
        problem = worksheet(f'scenarios.step.height="{height} m"')
        loop = sampled_loop(loop_model(problem), FS, 1)
        law = tustin_law(analytic_study(problem).design.gains.vector, loop.period, 700.0, problem.limits.coil_ampere_turns)
        scenario = worksheet_scenarios(problem)["step"]
        nl, lin = simulate_sampled(loop, law, scenario, horizon=0.02, nonlinear=True), simulate_sampled(loop, law, scenario, horizon=0.02)
        diffs.append(np.max(np.abs(nl.output("coil_ampere_turns") - lin.output("coil_ampere_turns"))))
        assert diffs[-1] < 1e-3 * np.max(np.abs(lin.output("coil_ampere_turns")))
    assert diffs[1] / diffs[0] == pytest.approx(4.0, rel=0.02)


def test_nonlinear_run_stops_at_gap_contact():
    """A step towards the magnet nearly as large as the gap closes it: the nonlinear run ends where z = z0 - (x - g) reaches 0 and says when,
    instead of integrating the singular K I^2/z^2 for ever; a small step never touches."""
    for height, touches in (("1e-4 m", False), ("-1.5 in", True)):
        problem = worksheet(f'scenarios.step.height="{height}"')
        loop = sampled_loop(loop_model(problem), FS, 1)
        law = tustin_law(analytic_study(problem).design.gains.vector, loop.period, 700.0, problem.limits.coil_ampere_turns)
        r = simulate_sampled(loop, law, worksheet_scenarios(problem)["step"], horizon=0.05, nonlinear=True)
        if touches:
            assert r.contact_time is not None and r.contact_time <= r.t[-1] + loop.period and len(r.t) < 201
            # at the last sample before contact the gap is still open, and the magnet is close to the rail
            z = loop.plant.gap - (r.analog[-1, 0] - r.inputs[-1, 1])
            assert 0 < z < loop.plant.gap
        else:
            assert r.contact_time is None and len(r.t) == 201
