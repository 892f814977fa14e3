"""The tuner on peaks (issue #29): the modal responses, peaks and gradients, the frequency features, and the pure check,
each held to something independent: matrix exponentials, a dense brute-force grid, finite differences, a higher-order
delay model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from maglev_opt.analysis.check import REFERENCE_PADE_ORDER, TIME_PADE_ORDER, Posing, time_peaks, time_structure
from maglev_opt.analysis.frequency import LoopGains, features, margins_table
from maglev_opt.analysis.limits import ACCURACY, time_kinds
from maglev_opt.analysis.modal import ScenarioSet, peak_gradients, signals_at
from maglev_opt.analysis.responses import ExactPeaks, worksheet_scenarios
from maglev_opt.analysis.robustness import loop_response
from maglev_opt.design.analytic import closed_form_design
from maglev_opt.design.sqp import solve_many
from maglev_opt.design.tuning import Tuner
from maglev_opt.model.closed_loop import PEAK_OUTPUTS, LoopStructure, StateSpace, peak_loop_function, peak_shifted
from maglev_opt.model.loop_model import loop_model
from problems import worksheet

#: The hybrid magnet's time limits, in the order of its peak outputs (PEAK_OUTPUTS); tests/test_normal_conducting.py
#: holds the normal-conducting loop's.
TIME_KINDS = time_kinds(LoopStructure())

#: The module loop tuned to the worksheet's limits (the tuner's optimum on problems/worksheet.toml, decentralized).
TUNED = [0.00021111997359124886, 0.029059936241585173, 96.94171716267479, 3207040.585016358]


@pytest.fixture(scope="module")
def setting():
    problem = worksheet('controller.structure="decentralized"')
    model = loop_model(problem)
    p = model.plant
    closed = closed_form_design(p.mass, p.stiffness, p.current_gain, problem.spec.damping, problem.spec.bandwidth).gains.vector
    return problem, model, closed


def _peak_loop(model, gains, order, plant=None):
    s = time_structure(model, order)
    p = plant or model.plant
    A, B, C, D = (np.array(M, dtype=float) for M in peak_loop_function(s)(gains, p.parameters, list(model.loop_parameters)))
    return s, StateSpace(A, B, C, D, s.state_names, output_names=PEAK_OUTPUTS)


@pytest.mark.parametrize("which", ["closed", "tuned"])
def test_modal_peaks_are_the_matrix_exponential_peaks(setting, which):
    """Every limited output's peak in every scenario and sign pattern, summed over the eigenbasis, against the sampled and
    Newton-refined peaks of matrix exponentials (ExactPeaks) on the same Pade-16 loop: 1e-11, the same times."""
    problem, model, closed = setting
    gains = closed if which == "closed" else TUNED
    found = time_peaks(model, gains, np.array(model.plant.parameters)[:, None], list(worksheet_scenarios(problem).values()))
    _, system = _peak_loop(model, gains, TIME_PADE_ORDER)
    shift = [model.delay if s else 0.0 for s in peak_shifted(time_structure(model))]
    for scenario in worksheet_scenarios(problem).values():
        for o, kind in enumerate(TIME_KINDS):
            best = None
            for variant in (scenario, *scenario.variants):
                ref = ExactPeaks(system, PEAK_OUTPUTS, samples_per_second=1e5 if variant.horizon < 2 else 2e4).peaks(variant)
                t, v = ref[PEAK_OUTPUTS[o]]
                if best is None or abs(v) > best[1]:
                    best = (t, abs(v))
            value = found.value[(scenario.name, kind)][0]
            assert value == pytest.approx(best[1], rel=1e-11), (scenario.name, kind)
            if scenario.name != "descent" or kind != "gap_error":  # the descent's gap is a plateau (1e-11 flat)
                assert found.time[(scenario.name, kind)][0] == pytest.approx(best[0] + shift[o], abs=1e-6)


def test_the_accurate_delay_model_meets_its_stated_accuracy(setting):
    """Pade-16 against Pade-32 at the closed form and at the tuned design: smooth outputs (gap, lagged coil) within
    1e-9, the rows read before the delay (the ramp rate) within ACCURACY['delayed']; and the values agree with no Pade
    at all where the loop has no delay (ACCURACY is then that of the sums)."""
    problem, model, closed = setting
    scenarios = list(worksheet_scenarios(problem).values())
    P = np.array(model.plant.parameters)[:, None]
    for gains in (closed, TUNED):
        accurate = time_peaks(model, gains, P, scenarios)
        reference = time_peaks(model, gains, P, scenarios, order=32)
        for s in scenarios:
            for kind in TIME_KINDS:
                a, r = accurate.value[(s.name, kind)][0], reference.value[(s.name, kind)][0]
                shifted = peak_shifted(time_structure(model))[TIME_KINDS.index(kind)]
                assert abs(a / r - 1) <= ACCURACY["delayed" if shifted else "smooth"], (s.name, kind, a, r)
    assert ACCURACY["delayed"] <= 2e-5 and ACCURACY["smooth"] <= 1e-9


def test_the_ramp_rate_is_read_before_the_delay_where_the_pade_model_is_accurate(setting):
    """The ramp rate Kf Ki e_c(t) = Kf Ki s(t - T) with the exact delay: the Pade approximant's own output rings at the
    delayed signal's kink (Pade-16 against Pade-32: 1e-5 off), its input does not; the check reads the input, T later."""
    problem, model, _ = setting
    step = worksheet_scenarios(problem)["step"]
    outputs = {}
    for order in (16, 32):
        s = time_structure(model, order)
        sys = model.__class__(s, model.plant, model.loop_parameters, (), ())
        system = sys.closed_loop(TUNED)
        outputs[order] = ExactPeaks(system, ("sc_ramp_rate",), samples_per_second=2e5).peaks(step)["sc_ramp_rate"][1]
        found = time_peaks(model, TUNED, np.array(model.plant.parameters)[:, None], [step], order=order)
        outputs[(order, "before")] = found.value[("step", "sc_ramp_rate")][0]
    after = abs(abs(outputs[16]) / abs(outputs[32]) - 1)
    before = abs(outputs[(16, "before")] / outputs[(32, "before")] - 1)
    assert before < after  # the input of the delay converges faster than its Pade output


def test_peak_gradients_are_the_finite_differences(setting):
    """The envelope-theorem gradient of each peak (Daleckii-Krein in the eigenbasis) against central differences of the
    value at the same time, in each gain."""
    problem, model, _ = setting
    from maglev_opt.design.rows import LoopData

    P = np.array(model.plant.parameters)[:, None]
    scen = [v for s in worksheet_scenarios(problem).values() for v in (s, *s.variants)]
    S = ScenarioSet.of(scen)
    data = LoopData.at(model, np.array(TUNED), P, frequency=False)
    found = time_peaks(model, TUNED, P, list(worksheet_scenarios(problem).values()))
    peaks = found.peaks
    G = peak_gradients(data.time, S, peaks, data.time_Ahat, data.time_dB, data.time_dC, data.time_dD)
    for j in range(4):
        h = 1e-6 * TUNED[j]
        values = []
        for sign in (1, -1):
            g = list(TUNED)
            g[j] += sign * h
            d = LoopData.at(model, np.array(g), P, frequency=False)
            values.append(signals_at(d.time, S, peaks.model, peaks.output, peaks.scenario, peaks.tau)[0])
        fd = (values[0] - values[1]) / (2 * h)
        scale = np.maximum(np.abs(peaks.value), 1e-300) / TUNED[j]
        assert np.max(np.abs(fd - G[:, j]) / scale) < 1e-5, j


def test_frequency_features_are_a_brute_force_grid_and_the_exact_delay(setting):
    """Ms, phase and delay margins and gain margins from the refined features against a brute-force linear grid of
    200,001 points around each, with the exact e^{-jwT}; and the Nyquist premise: stable below the delay margin, not
    above it."""
    problem, model, closed = setting
    free = model.without_delay
    for gains in (closed, TUNED):
        loop = free.loop_gain(gains)
        r = margins_table(features(LoopGains.from_state_spaces([loop], model.delay)), 1)[0]
        w = np.linspace(0.9 * r["Ms_frequency"], 1.1 * r["Ms_frequency"], 200001)
        brute = np.max(1 / np.abs(1 + loop_response(loop, w, model.delay)))
        assert brute <= r["Ms"] * (1 + 1e-12) and brute == pytest.approx(r["Ms"], rel=1e-9)
        wc = r["crossover_frequency"]
        L = loop_response(loop, np.array([wc]), model.delay)[0]
        assert abs(L) == pytest.approx(1.0, abs=1e-12)
        assert r["phase_margin"] == pytest.approx(math.pi - abs(np.angle(L)), abs=1e-12)
        for wp in r["phase_crossovers"]:
            Lp = loop_response(loop, np.array([wp]), model.delay)[0]
            assert abs(Lp.imag) <= 1e-12 * abs(Lp) and Lp.real < 0
        for factor, stable in ((0.99, True), (1.01, False)):
            rr = margins_table(features(LoopGains.from_state_spaces([loop], model.delay + factor * r["delay_margin"])), 1)[0]
            assert rr["stable_with_delay"] is stable


def test_the_check_widens_a_tolerance_it_cannot_vouch_for(setting):
    """Each time limit's value is verified against a matrix exponential and Pade-28 at its worst model: the tolerance it
    carries is at least the stated one, and every limit is decided with it to spare."""
    problem, _, closed = setting
    table = Posing.of(problem).check(TUNED)
    for c in table.limits:
        if c.key.kind in TIME_KINDS:
            assert c.value_tolerance >= ACCURACY["smooth"]
            known = c.value * (1 + c.value_tolerance)
            assert c.satisfied is (known <= c.bound)
    assert REFERENCE_PADE_ORDER > TIME_PADE_ORDER
    assert table.satisfied and table.objective == pytest.approx(4.8422138845e-05, rel=1e-9)


def test_lockstep_slsqp_is_slsqp(setting):
    """Several small NLPs stepped together give each what scipy's own SLSQP gives it alone."""
    import scipy.optimize

    rng = np.random.default_rng(3)
    problems = []
    for _ in range(4):
        Q = rng.normal(size=(3, 3))
        Q = Q @ Q.T + 3 * np.eye(3)
        c0 = rng.normal(size=3)
        problems.append((Q, c0))

    def one(k, x):
        Q, c0 = problems[k]
        f = 0.5 * x @ Q @ x + c0 @ x
        return f, Q @ x + c0, np.array([1.0 - x @ x, x[0] + 0.5]), np.vstack([-2 * x, [1.0, 0.0, 0.0]])

    bounds = [(-np.ones(3), np.ones(3))] * 4
    x0 = [np.full(3, 0.1 * (k + 1)) for k in range(4)]
    together = solve_many(x0, bounds, lambda ks, X: [one(k, x) for k, x in zip(ks, X)])
    for k in range(4):
        alone = scipy.optimize.minimize(lambda x, k=k: one(k, x)[:2], x0[k], jac=True, method="SLSQP", bounds=list(zip(*bounds[k])),
                                        constraints=[{"type": "ineq", "fun": lambda x, k=k: one(k, x)[2],
                                                      "jac": lambda x, k=k: one(k, x)[3]}], options={"ftol": 1e-12, "maxiter": 100})
        assert np.array_equal(together[k].x, alone.x) and together[k].nit == alone.nit


def test_the_module_loop_optimum_sits_on_its_bounds_less_their_accuracy(setting):
    """The worksheet's module loop at its 9 models: optimal, below the prototype's 4.8433e-5 m, every limit met strictly
    in the check, and the active ones at their bounds less their stated accuracy (no back-off)."""
    problem, _, _ = setting
    result = Tuner(problem).solve()
    assert result.ok and result.objective <= 4.8433e-5
    assert result.solver["multistart"]["reached_best"] >= 6
    active = [c for c in result.constraints if c.active]
    assert {c.key.kind for c in active} >= {"coil_current", "Ms"}
    for c in active:
        gap = (c.bound - c.value) / c.bound if c.sense == "upper" else (c.value - c.bound) / c.bound
        assert 0 <= gap <= 3 * c.value_tolerance + 3e-9, (c.name, gap, c.value_tolerance)  # and SLSQP's 1e-9
    # Warm from its own optimum: a KKT point of its rows already, no SLSQP iteration, the same design.
    again = Tuner(problem).solve(warm_start=result.warm_start)
    assert again.ok and again.solver["iterations"] == 0 and again.objective == pytest.approx(result.objective, rel=1e-12)


def test_a_warm_start_that_does_not_fit_is_solved_cold_with_a_note(setting):
    """The new user's crash class: a warm start from another NLP (one variable more, the feasibility phase's) enters a
    tuner whose NLP has fewer variables. It is shape-checked: solved cold, said so, never a crash."""
    problem, _, _ = setting
    short = worksheet('controller.structure="decentralized"', "tune.starts=1")
    result = Tuner(short).solve(warm_start={"x": [0.0, 0.5, -0.5, 1.0, 0.3]})
    assert result.status.value in ("optimal", "not_verified", "no_feasible_design_found")
    assert any("does not fit this NLP" in m for m in result.messages)


def test_sums_over_half_the_spectrum_are_the_sums_over_all_of_it():
    """A real loop's conjugate pairs taken once (HalfSpectrum): Re sum_k a_k f(lambda_k) over the whole spectrum is the
    folded sum over the half, for f = e^{lambda t} and for phi_s and phi_r; expand gives the spectrum's values back."""
    from maglev_opt.analysis.modal import HalfSpectrum, _phi

    rng = np.random.default_rng(7)
    A = rng.normal(size=(6, 9, 9))
    A[0] = np.diag(-np.arange(1.0, 10.0))  # all real
    lam = np.linalg.eigvals(A)
    half = HalfSpectrum.of(lam)
    assert half.kept.sum(axis=1).tolist() == [int(np.sum(row.imag >= 0)) for row in lam]
    a = rng.normal(size=(6, 3, 9)) + 1j * rng.normal(size=(6, 3, 9))  # weights, per loop and 3 outputs
    t = np.array([0.0, 1e-3, 0.3, 2.0])[None, :, None]
    for f in (lambda z: np.exp(z * t), *(lambda z, j=j: _phi(z, t)[j] for j in range(2))):
        whole = np.einsum("mqn,mtn->mqt", a, f(lam[:, None, :])).real
        folded = np.einsum("mqh,mth->mqt", half.fold(a), f(half.lam[:, None, :])).real
        assert np.allclose(folded, whole, rtol=1e-12, atol=1e-12 * np.abs(whole).max())
    assert np.array_equal(half.expand(half.lam[:, None, :])[:, 0], lam)


def test_peaks_sampled_a_block_of_loops_at_a_time_are_those_of_all_at_once(setting, monkeypatch):
    """sampled_peaks forms the responses a few loops at a time (memory); the peaks, their order and their brackets are
    those of one local_maxima over every loop's responses."""
    import maglev_opt.analysis.modal as modal
    from maglev_opt.design.rows import LoopData

    problem, model, closed = setting
    P = Posing.of(problem).models.parameters(model.plant)
    loops = LoopData.at(model, np.array(TUNED), P, frequency=False, order=6).time
    S = ScenarioSet.of([v for s in worksheet_scenarios(problem).values() for v in (s, *s.variants)])
    outputs = list(range(len(PEAK_OUTPUTS)))
    tau = modal.scan_grid(loops, S, outputs, float(S.horizons.max()), resolution=0.7, floor=1e-7)
    ends = np.tile(S.horizons[:, None], (1, len(outputs)))
    Y = modal.scenario_responses(modal.basis_responses(loops, S.breakpoints, outputs, tau), loops, S, S.breakpoints, outputs, tau)
    for kw in ({"keep": 4}, {"relative": 0.98, "keep": 3}):
        si, mi, oi, ki = modal.local_maxima(Y, tau, np.broadcast_to(ends[:, None, :], Y.shape[:3]), **kw)
        monkeypatch.setattr(modal, "_BLOCK_SAMPLES", Y[:, :2].size)  # two loops a block
        peaks, lo, hi = modal.sampled_peaks(loops, S, outputs, tau, ends, **kw)
        assert np.array_equal(peaks.scenario, si) and np.array_equal(peaks.model, mi) and np.array_equal(peaks.output, oi)
        assert np.array_equal(peaks.tau, tau[ki]) and np.array_equal(peaks.value, Y[si, mi, oi, ki])
        assert np.all(lo <= peaks.tau) and np.all(peaks.tau <= np.maximum(hi, peaks.tau))


def test_margins_of_a_batch_are_each_loops_own(setting):
    """margins (one vectorized pass over a batch, the screen's) gives each loop the figures margins_table gives it
    alone: Ms, the phase margin at its lowest-margin crossover, delay and gain margins, the Nyquist premise; a loop
    whose gain never reaches 1 has no crossover (phase and delay margins infinite)."""
    from maglev_opt.analysis.frequency import margins

    problem, model, closed = setting
    free = model.without_delay
    loops = [free.loop_gain(closed), free.loop_gain(TUNED), free.loop_gain([g * f for g, f in zip(TUNED, (1, 1, 1, 1e-3))])]
    batch = margins(features(LoopGains.from_state_spaces(loops, model.delay)), len(loops))
    for i, loop in enumerate(loops):
        alone = margins_table(features(LoopGains.from_state_spaces([loop], model.delay)), 1)[0]
        for key, value in batch.items():
            assert value[i] == pytest.approx(alone[key], rel=1e-12, nan_ok=True), (i, key)
    # k / (s + 1): gain 0.1 never reaches 1 (no crossover), gain 10 does once.
    lag = LoopGains.of(-np.ones((2, 1, 1)), np.ones((2, 1)), np.array([[0.1], [10.0]]), np.zeros(2), model.delay)
    lagged = margins(features(lag), 2)
    assert lagged["phase_margin"][0] == math.inf and lagged["delay_margin"][0] == math.inf
    assert math.isnan(lagged["crossover_frequency"][0]) and lagged["crossover_frequency"][1] == pytest.approx(math.sqrt(99), rel=1e-12)


def test_a_peak_on_a_plateau_says_from_when_it_is_reached():
    """The worksheet's tuned heave channel on the descent: the gap error's maximum falls at the horizon's end, on a
    steady error reached long before; the limit says from when (within PLATEAU of its peak), checked against matrix
    exponentials of the same loop at that time and a grid step before it."""
    import json

    from maglev_opt.analysis.check import PLATEAU, PLATEAU_SAMPLES, Posing, _expm_value, loop_batch, time_peaks, time_structure
    from maglev_opt.vehicle import channel_set
    from problems import ROOT, worksheet

    problem = worksheet()
    channel = channel_set(problem).channels[0]
    summary = json.loads((ROOT / "results" / "worksheet" / "summary.json").read_text())
    gains = [summary["tune"]["channels"][channel.name]["gains"][k] for k in ("Ka", "Kv", "Ki", "Kf")]
    posing = Posing.of(problem, **channel.tuner_options)
    table = posing.check(gains)
    descent = next(c for c in table.limits if c.key.kind == "gap_error" and c.key.scenario == "descent")
    assert descent.plateau_from is not None and descent.plateau_from < 0.1 * descent.time
    early = [c for c in table.limits if c.key.kind == "gap_error" and c.key.scenario == "gust"]
    assert all(c.plateau_from is None for c in early)  # a sharp peak has no plateau
    P = posing.models.parameters(posing.loop.plant)
    tp = time_peaks(posing.loop, gains, P, posing.spec.scenarios)
    k = tp.where[("descent", "gap_error")][descent.model]
    s, o = int(tp.peaks.scenario[k]), int(tp.peaks.output[k])
    A, B, C, D = (x[descent.model] for x in loop_batch("peak", time_structure(posing.loop), gains, P, posing.loop.loop_parameters))
    shift = float(tp.shifts[o])
    step = float(tp.scenarios.horizons[s] - shift) / (PLATEAU_SAMPLES - 1)
    at = abs(_expm_value(A, B, C, D, tp.scenarios, s, o, descent.plateau_from - shift))
    before = abs(_expm_value(A, B, C, D, tp.scenarios, s, o, descent.plateau_from - shift - step))
    assert at >= descent.value * (1 - PLATEAU) * (1 - 1e-9) and before < descent.value * (1 - PLATEAU)
