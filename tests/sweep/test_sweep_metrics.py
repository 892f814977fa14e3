"""Each per-point figure against an independent computation: the analytic job, the H-inf norm, eigenvalues, the spec."""

from __future__ import annotations

import numpy as np
import pytest
from helpers_sweep import problem

from maglev_opt.analysis.limits import ACCURACY
from maglev_opt.analysis.responses import worksheet_scenarios
from maglev_opt.certify import hinf_norm
from maglev_opt.jobs.analytic import analytic_study
from maglev_opt.sweep import dominant_mode, loop_figures, scenario_peaks

DYNAMICS = ('loop.coil_time_constant="2 ms"', 'loop.delay="0.5 ms"', 'loop.sensor_bandwidth="300 Hz"')
IDEAL = ('loop.coil_time_constant="0 s"', 'loop.delay="0 s"', 'loop.sensor_bandwidth="0 Hz"')  # sweep.toml has dynamics


@pytest.fixture(scope="module", params=["ideal", "dynamics"])
def study(request):
    return analytic_study(problem(*(DYNAMICS if request.param == "dynamics" else IDEAL)))


def _sweep_peaks(study):
    design = study.design
    return scenario_peaks(study.model, design.gains.vector, study.model.plant, worksheet_scenarios(study.problem))


def test_scenario_peaks_are_the_checks_and_agree_with_an_exact_reference(study):
    """The sweep's peaks are the pure check's (the accurate delay model): without a delay they are the analytic
    job's exact peaks; with one, an exact matrix-exponential search on a Pade cascade (4 x 4) of the delay."""
    from maglev_opt.analysis.responses import ExactPeaks

    got = _sweep_peaks(study)
    if study.model.delay == 0.0:
        system = study.evaluation.system
    else:
        system = study.model.with_delay_sections(4, 4).closed_loop(study.design.gains.vector)  # higher cascades defeat expm
    exact = ExactPeaks(system, ("gap_error", "coil_ampere_turns"))
    # Each peak to its stated accuracy (the delay model's, with a delay).
    rel = ACCURACY["smooth"] if study.model.delay == 0.0 else ACCURACY["delayed"]
    for name, scenario in worksheet_scenarios(study.problem).items():
        ref = {out: max(abs(exact.peaks(v)[out][1]) for v in (scenario, *scenario.variants)) for out in exact.outputs}
        assert got[f"{name}_peak_gap_error"] == pytest.approx(ref["gap_error"], rel=rel), name
        assert got[f"{name}_peak_coil_current"] == pytest.approx(ref["coil_ampere_turns"], rel=rel), name
        if study.model.delay == 0.0:  # the same loop as the analytic job's: its reported figures
            assert got[f"{name}_peak_gap_error"] == pytest.approx(study.evaluation.metrics[name]["peak_gap_error"], rel=1e-10)


def test_peaks_against_a_fine_exact_grid(study):
    """Independent of the refinement: the exact response on a 20x finer grid never exceeds the peak (and comes close)."""
    from maglev_opt.analysis.responses import simulate

    for name, scenario in worksheet_scenarios(study.problem).items():
        ref = study.evaluation.metrics[name]
        # A scenario with sign variants (the combined one) peaks at its worst pattern.
        sampled = max(float(np.max(np.abs(simulate(study.evaluation.system, v, samples_per_second=40000.0).output("gap_error"))))
                      for v in (scenario, *scenario.variants))
        assert sampled <= ref["peak_gap_error"] * (1 + 1e-12), name
        assert sampled == pytest.approx(ref["peak_gap_error"], rel=1e-6), name


def test_ms_equals_the_hinf_norm_of_the_sensitivity(study):
    L = study.model.loop_gain(study.design.gains.vector)
    k = 1.0 / (1.0 + L.D[0, 0])
    Ms = hinf_norm(L.A - k * L.B @ L.C, k * L.B, -k * L.C, np.array([[k]]))
    assert loop_figures(L)["Ms"] == pytest.approx(Ms, rel=1e-8)


def _abscissa_with_gain(L, k):
    return np.max(np.linalg.eigvals(L.A - k * L.B @ L.C / (1.0 + k * L.D[0, 0])).real)


def test_gain_margins_are_where_closed_loop_poles_cross_the_axis(study):
    L = study.model.loop_gain(study.design.gains.vector)
    # k = 1 must be the problem's own closed loop (sign convention of L)
    assert _abscissa_with_gain(L, 1.0) == pytest.approx(study.evaluation.system.spectral_abscissa, rel=1e-9)
    f = loop_figures(L)
    lo, hi = f["gain_margin_lower"], f["gain_margin_upper"]
    assert 0 < lo < 1
    assert _abscissa_with_gain(L, lo * 0.999) > 0 > _abscissa_with_gain(L, lo * 1.001)
    if study.model.loop_parameters == (0.0, 0.0, 0.0):
        # biproper ideal loop (worksheet.md section 6): no upper gain margin, no gain crossover (margins' convention: inf)
        assert hi == np.inf and f["phase_margin"] == np.inf and f["delay_margin"] == np.inf
        assert _abscissa_with_gain(L, 1e4) < 0
    else:
        assert _abscissa_with_gain(L, hi * 0.999) < 0 < _abscissa_with_gain(L, hi * 1.001)
        # a pure phase lag of pm at the crossover destabilises: |L| = 1 there, so 1 + L e^{-j pm} = 0
        assert 0 < f["phase_margin"] < np.pi and 0 < f["delay_margin"] < 0.1


def test_closed_form_achieves_the_specified_bandwidth_and_damping():
    s = analytic_study(problem(*IDEAL))
    mode = dominant_mode(s.evaluation.system)
    assert mode["bandwidth"] == pytest.approx(s.problem.spec.bandwidth, rel=1e-10)
    assert mode["damping"] == pytest.approx(s.problem.spec.damping, rel=1e-10)
