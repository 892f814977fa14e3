"""The tuner's limits as the real loop sees them: exact delay, worst-sign combined scenario, ramp rate, strictness."""

import math

import casadi as ca
import numpy as np
import pytest

from maglev_opt.analysis.evaluate import evaluate_design
from maglev_opt.analysis.responses import simulate, worksheet_scenarios
from maglev_opt.analysis.robustness import loop_response, margins
from maglev_opt.design.analytic import closed_form_design
from maglev_opt.design.tuning import Tuner
from maglev_opt.model.closed_loop import pade_modal_state_space, pade_state_space
from maglev_opt.model.loop_model import loop_model
from problems import KA_TURN, worksheet


@pytest.fixture(scope="module")
def closed_form():
    problem = worksheet()
    model = loop_model(problem)
    p = model.plant
    gains = closed_form_design(p.mass, p.stiffness, p.current_gain, problem.spec.damping, problem.spec.bandwidth).gains
    return problem, model, list(gains.vector)


def test_modal_pade_is_the_companion_pade():
    """The well-conditioned realization has the same transfer function as the companion form, every order."""
    T = ca.SX.sym("T")
    w = np.logspace(0, 5, 40)
    for order in range(1, 7):
        responses = []
        for form in (pade_modal_state_space, pade_state_space):
            A, B, C, D = (np.atleast_2d(np.array(M, dtype=float)) for M in ca.Function("p", [T], list(form(T, order)))(1e-3))
            responses.append(np.array([(C @ np.linalg.solve(1j * x * np.eye(order) - A, B) + D)[0, 0] for x in w]))
        assert np.max(np.abs(responses[0] - responses[1])) < 1e-12


def test_exact_delay_margins(closed_form):
    """Ms with e^{-sT} is the limit of Pade cascades; the delay margin is the delay-free one minus T."""
    problem, model, gains = closed_form
    T = model.delay
    free = margins(model.without_delay.loop_gain(gains))
    exact = margins(model.without_delay.loop_gain(gains), delay=T)
    assert exact.stable_with_delay is True
    assert exact.delay_margin == pytest.approx(free.delay_margin - T, rel=1e-9)
    assert exact.gain_crossovers == pytest.approx(free.gain_crossovers, rel=1e-9)  # |e^{-jwT}| = 1
    cascade = [margins(model.with_delay_sections(n, 6).loop_gain(gains)).Ms for n in (1, 2, 4)]
    assert abs(cascade[-1] / exact.Ms - 1) < 1e-6  # converged cascade and the exact delay agree
    assert abs(margins(model.loop_gain(gains)).Ms / exact.Ms - 1) > 1e-3  # the problem's Pade-2 does not
    # Independent of the refinement: a brute-force linear grid around the peak.
    w = np.linspace(0.9 * exact.Ms_frequency, 1.1 * exact.Ms_frequency, 200001)
    brute = np.max(1 / np.abs(1 + loop_response(model.without_delay.loop_gain(gains), w, T)))
    assert brute <= exact.Ms * (1 + 1e-12) and brute == pytest.approx(exact.Ms, rel=1e-8)


def test_exact_delay_stability_is_the_delay_margin(closed_form):
    """A delay beyond the delay-free loop's delay margin destabilizes: the Nyquist test says so."""
    _, model, gains = closed_form
    free = margins(model.without_delay.loop_gain(gains))
    assert margins(model.without_delay.loop_gain(gains), delay=0.99 * free.delay_margin).stable_with_delay is True
    assert margins(model.without_delay.loop_gain(gains), delay=1.01 * free.delay_margin).stable_with_delay is False
    # The Pade cascade agrees: stable just below, unstable just above (delay as a loop parameter).
    for factor, stable in ((0.99, True), (1.01, False)):
        m = model.with_delay_sections(4, 6)
        m = type(m)(m.structure, m.plant, (m.loop_parameters[0], m.loop_parameters[1], factor * free.delay_margin),
                    m.corrections, m.notes)
        assert (m.closed_loop(gains).spectral_abscissa < 0) is stable


def test_step_coil_peak_converges_to_the_exact_delay(closed_form):
    """The closed form's 0.25 in step: 30.64 kA-turn through Pade-2, 30.69 with the delay itself (issue #13)."""
    problem, model, gains = closed_form
    step = worksheet_scenarios(problem)["step"]
    assert problem.scenarios.step.height == pytest.approx(0.25 * 0.0254)
    peaks = [evaluate_design(model.with_delay_sections(n, order), {"step": step}, gains).metrics["step"]["peak_coil_current"]
             for order, n in ((2, 1), (4, 2), (6, 2), (6, 3))]
    assert peaks[0] / KA_TURN == pytest.approx(30.64, abs=0.01)
    assert peaks[-1] / KA_TURN == pytest.approx(30.69, abs=0.01)
    assert abs(peaks[-1] / peaks[-2] - 1) < 1e-6 and abs(peaks[-2] / peaks[-3] - 1) < 1e-4


def test_combined_scenario_is_the_worst_sign_pattern(closed_form):
    """The combined peak is max_t (|gust| + |descent| + |step|), the worst of the sign patterns, not the + + + sum."""
    problem, model, gains = closed_form
    sc = worksheet_scenarios(problem)
    combined = sc["combined"]
    assert len(combined.variants) == 3
    metrics = evaluate_design(model, sc, gains).metrics
    system = model.closed_loop(gains)
    # Independent: each part's coil response on one fine grid, absolute values summed.
    t = np.linspace(0, 0.01, 2001)  # the coil peaks within a few ms of the step
    total = np.zeros_like(t)
    for name in ("gust", "descent", "step"):
        r = simulate(system, sc[name])
        total += np.abs([r.exact(x)[1] for x in t])
    plus = simulate(system, combined)
    same_signs = float(np.max(np.abs(plus.output("coil_ampere_turns"))))
    assert metrics["combined"]["peak_coil_current"] > same_signs * 1.01  # the + + + sum partly cancels
    assert metrics["combined"]["peak_coil_current"] >= np.max(total) * (1 - 1e-9)
    assert metrics["combined"]["peak_coil_current"] == pytest.approx(np.max(total), rel=1e-4)
    assert "signs" in metrics["combined"]["peak_coil_current_signs"]


def test_ramp_rate_output_is_the_derivative_of_the_superconducting_current(closed_form):
    problem, model, gains = closed_form
    r = simulate(model.closed_loop(gains), worksheet_scenarios(problem)["gust"])
    i_sc, i_ramp = r.system.output_names.index("sc_ampere_turns"), r.system.output_names.index("sc_ramp_rate")
    scale = np.max(np.abs(r.output("sc_ramp_rate")))
    for t in (0.0015, 0.003, 0.01, 0.1, 0.7):
        h = 1e-7
        derivative = (r.exact(t + h)[i_sc] - r.exact(t - h)[i_sc]) / (2 * h)
        assert derivative == pytest.approx(r.exact(t)[i_ramp], abs=1e-6 * scale)


def test_check_is_strict_and_names_its_delay_model(closed_form):
    """Every limit row: satisfied exactly when value is within its bound; a margin and a delay model always."""
    problem, _, gains = closed_form
    rows = Tuner(problem).posing.check(gains).limits
    assert rows
    for c in rows:
        if c.name == "closed-loop stability":
            continue
        # Strictly, with the value's stated accuracy to spare.
        known = c.value * (1 + c.value_tolerance) if c.sense == "upper" else c.value * (1 - c.value_tolerance)
        inside = known <= c.bound if c.sense == "upper" else known >= c.bound
        assert c.satisfied is inside
        assert (c.margin_to_bound >= 0) is (c.value <= c.bound if c.sense == "upper" else c.value >= c.bound)
        assert c.delay_model and ("exact" in c.delay_model or "Pade" in c.delay_model)
    names = {c.name for c in rows}
    assert {"peak superconductor ramp rate, step", "peak superconductor ramp rate, combined"} <= names
    ms = next(c for c in rows if c.name == "Ms")
    assert ms.delay_model == "exact e^{-sT}" and ms.value == pytest.approx(4.744, abs=1e-3)  # issue #13's figure
    assert not math.isnan(ms.margin_to_bound)


NO_TIME_LIMITS = ('constraints.coil_limit_scenarios="none"', 'constraints.gust_gap="0 in"', 'constraints.descent_gap="0 in"',
                  'limits.superconductor_ramp_rate="0 A/s"')


@pytest.mark.parametrize("extra, says", [
    (('constraints.max_sensitivity=0', 'constraints.phase_margin="0 deg"', 'constraints.delay_margin="0 s"'), "no limit at all"),
    (('loop.coil_time_constant="0 s"', 'loop.delay="0 s"', 'loop.sensor_bandwidth="0 Hz"'), "ideal loop"),
])
def test_unbounded_tuning_problem_exits_2_with_one_line(extra, says, capsys):
    from maglev_opt.cli.main import main
    from problems import WORKSHEET

    args = ["tune", str(WORKSHEET)]
    for item in NO_TIME_LIMITS + extra:
        args += ["--set", item]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and says in err and "worksheet.toml: constraints:" in err and "fix:" in err


def _eigen_crossing_gain(loop, up: bool) -> float:
    """Independent gain margin: the factor k on L at which a pole of 1 + k L = 0 (eigenvalues of
    A - k B C / (1 + k D)) first reaches the imaginary axis, by a scan and bisection on the eigenvalues."""
    def unstable(k):
        A = loop.A - k * loop.B @ loop.C / (1.0 + k * loop.D[0, 0])
        return np.max(np.linalg.eigvals(A).real) >= 0

    ks = np.geomspace(1.0, 10.0 if up else 0.05, 400)[1:]
    k_bad = next(k for k in ks if unstable(k))
    k_ok = ks[np.nonzero(ks == k_bad)[0][0] - 1] if k_bad != ks[0] else 1.0
    for _ in range(60):
        mid = 0.5 * (k_ok + k_bad)
        k_ok, k_bad = (k_ok, mid) if unstable(mid) else (mid, k_bad)
    return 0.5 * (k_ok + k_bad)


@pytest.mark.slow
def test_gain_margins_damping_and_decay_rate_are_nlp_rows():
    """Both gain margins, the damping minimum and the decay rate are NLP rows and carry the NLP's own value;
    the NLP reads the same exact delay as the check, so a binding upper gain margin lands at its bound less its
    stated accuracy, with no back-off; each figure agrees with an independent one: gain margins by eigenvalue
    bisection on a finer Pade cascade of the delay (6 x 3), damping and decay rate from the eigenvalues of each
    model's closed loop."""
    from maglev_opt.model.magnet import OperatingPoint

    problem = worksheet('constraints.gain_margin_upper=2.5', 'constraints.gain_margin_lower=0.3',
                        'constraints.damping_min=0.3', 'constraints.decay_rate_min="5 rad/s"')
    tuner = Tuner(problem)
    result = tuner.solve()
    assert result.ok
    rows = {c.name: c for c in result.constraints}
    for name in ("upper gain margin", "lower gain margin", "closed-loop damping", "decay rate"):
        c = rows[name]
        assert c.satisfied and (c.value >= c.bound if c.sense == "lower" else c.value <= c.bound)
        assert c.nlp_value is not None
        # One delay model in the NLP and the check: the NLP's value is the check's, to the check's accuracy.
        assert c.nlp_value == pytest.approx(c.value, rel=1e-8)
    upper = rows["upper gain margin"]
    assert upper.active and upper.value > upper.bound
    assert upper.value == pytest.approx(upper.bound, rel=1e-6)  # at its bound, less its stated accuracy
    fine = tuner.model.with_delay_sections(3, 6)
    plant = tuner.model.plant
    worst_up, worst_low, worst_damping, worst_rate = math.inf, 0.0, math.inf, math.inf
    for fm, fk, fi in tuner.all_factors:
        op = OperatingPoint(plant.mass * fm, plant.stiffness * fk, plant.current_gain * fi, "model")
        loop = fine.loop_gain(result.gains.vector, op)
        worst_up = min(worst_up, _eigen_crossing_gain(loop, up=True))
        worst_low = max(worst_low, _eigen_crossing_gain(loop, up=False))
        poles = np.linalg.eigvals(tuner.model.closed_loop(result.gains.vector, op).A)
        worst_damping = min(worst_damping, float(np.min(-poles.real / np.abs(poles))))
        worst_rate = min(worst_rate, float(-np.max(poles.real)))
    assert upper.value == pytest.approx(worst_up, rel=1e-3)
    assert rows["lower gain margin"].value == pytest.approx(worst_low, rel=1e-3)
    # The NLP's damping and decay rate come from the roots of its characteristic polynomial, the check's
    # from the eigenvalues: the same Pade model, two computations.
    for name, independent in (("closed-loop damping", worst_damping), ("decay rate", worst_rate)):
        assert rows[name].value == pytest.approx(independent, rel=1e-9)
        assert rows[name].nlp_value == pytest.approx(independent, rel=1e-6)
