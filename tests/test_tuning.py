"""The tuner: closed-form agreement (worksheet and random plants), failures as data, a real tuning solve."""

import json
import math

import numpy as np
import pytest

from maglev_opt.cli.main import main
from maglev_opt.design.analytic import closed_form_design
from maglev_opt.design.tuning import Tuner, TuneStatus
from maglev_opt.model.magnet import OperatingPoint
from maglev_opt.problem import load_problem
from problems import ROOT

CLOSED_FORM = ROOT / "problems" / "closed_form.toml"


def _rel(a, b):
    return abs(a / b - 1)


def test_closed_form_mode_equals_closed_form_worksheet():
    p = load_problem(CLOSED_FORM)
    r = Tuner(p).solve()
    assert r.status is TuneStatus.OPTIMAL
    d = closed_form_design(p.plant.mass, p.plant.stiffness, p.plant.current_gain, p.spec.damping, p.spec.bandwidth)
    for k in ("Ka", "Kv", "Ki", "Kf"):
        assert _rel(getattr(r.gains, k), getattr(d.gains, k)) <= 1e-8, k
    assert r.solver["iterations"] > 0  # it started away from the answer


@pytest.mark.parametrize("seed", range(6))
def test_closed_form_mode_random_plants(seed):
    rng = np.random.default_rng(seed)
    damping = rng.uniform(0.4, 1.0)
    hz = rng.uniform(3, 20)
    p = load_problem(CLOSED_FORM, [f"spec.damping={damping}", f'spec.bandwidth="{hz} Hz"'])
    tuner = Tuner(p)
    m = rng.uniform(1e3, 1e5)
    wol = rng.uniform(10, 40)
    plant = OperatingPoint(m, m * wol**2, rng.uniform(10, 500), "random")
    r = tuner.solve(plant)
    d = closed_form_design(plant.mass, plant.stiffness, plant.current_gain, damping, p.spec.bandwidth)
    assert r.status is TuneStatus.OPTIMAL
    for k in ("Ka", "Kv", "Ki", "Kf"):
        assert _rel(getattr(r.gains, k), getattr(d.gains, k)) <= 1e-8, (k, seed)


def test_closed_form_cli(capsys):
    assert main(["tune", str(CLOSED_FORM), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["status"] == "optimal"
    for k in ("Ka", "Kv", "Ki", "Kf"):
        assert _rel(r["gains"][k], r["analytic"][k]) <= 1e-8


@pytest.mark.slow
def test_unreachable_spec_exits_1_with_least_violation(tmp_path, capsys):
    """A gust bound far below what any controller with a 1 ms delay can hold: no feasible design found (never
    "infeasible", which would need a proof), exit 1, with the feasibility phase's least violation and its design."""
    code = main(["tune", str(ROOT / "problems" / "worksheet.toml"), "--json", "--out", str(tmp_path),
                 "--set", 'controller.structure="decentralized"', "--set", 'constraints.gust_gap="0.00001 in"', "--set", "uncertainty.mass_min=1.0",
                 "--set", "uncertainty.mass_max=1.0", "--set", "uncertainty.stiffness=0.0", "--set", "uncertainty.current_gain=0.0",
                 "--set", "tune.starts=3"])
    captured = capsys.readouterr()
    assert code == 1
    r = json.loads(captured.out)
    assert r["status"] == "no_feasible_design_found"
    least = r["solver"]["least_violation"]
    # The feasibility phase is global whatever tune.starts says: the screen's least-violating stable points over the
    # whole box (and the objective phase's best where the multistart ran first; here every screened design misses
    # the gust bound by far, so the min-max runs first).
    from maglev_opt.design.tuning import FEASIBILITY_STARTS
    assert "peak gap error, gust" in least["binding_limits"] and least["starts"] == FEASIBILITY_STARTS
    assert least["screened"] >= FEASIBILITY_STARTS
    # The reported least violation is the independent check's, at the reported design: the largest relative
    # excess over the bounds (value / bound - 1 above an upper one, bound / value - 1 below a lower one), each value
    # taken as far to the wrong side as its tolerance allows.
    def excess(c):
        if c["sense"] == "upper":
            return c["value"] * (1 + c["value_tolerance"]) / c["bound"] - 1
        return c["bound"] / (c["value"] * (1 - c["value_tolerance"])) - 1

    bounded = [c for c in r["constraints"] if c["bound"] > 0 and c["value"] > 0]
    assert least["least_max_normalized_violation"] == pytest.approx(max(map(excess, bounded)), rel=1e-12)
    # At a min-max point the limits that fight are level: the gust gap is one of them, each within a factor 2 of
    # the largest excess.
    gust = next(c for c in r["constraints"] if c["name"] == "peak gap error, gust")
    assert excess(gust) >= 0.5 * least["least_max_normalized_violation"]
    assert all(excess(next(c for c in bounded if c["name"] == n)) >= 0.5 * least["least_max_normalized_violation"]
               for n in least["binding_limits"])
    assert least["least_max_normalized_violation"] > 1.0  # 0.00001 in is out of reach by far
    assert least["gains"]["Ki"] == pytest.approx(r["gains"]["Ki"], rel=1e-12)
    assert r["constraints"], "the violated limits are listed with their values"
    assert r["status"] != "optimal" and "design failure" in captured.err
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == r["status"]  # nothing computed is lost


@pytest.mark.slow
def test_tuning_meets_sensitivity_limit_closed_form_breaks_it():
    """With Ms <= 2 only, the tuner finds a design the independent check accepts; the closed form has Ms > 2."""
    p = load_problem(ROOT / "problems" / "worksheet.toml", [
        'constraints.gust_gap="0 in"', 'constraints.descent_gap="0 in"', 'constraints.phase_margin="0 deg"',
        'constraints.delay_margin="0 s"', 'constraints.coil_limit_scenarios="none"', "constraints.max_sensitivity=2.0",
        "uncertainty.mass_min=1.0", "uncertainty.mass_max=1.0", "uncertainty.stiffness=0.0", "uncertainty.current_gain=0.0",
        # Ms alone leaves the gust optimum near the stability edge: the re-solve after backing off the
        # Ms rows (the exact delay reads Ms 0.14 % above the Pade-2 rows) took 384 iterations (measured).
        "tune.max_iterations=2000"])
    r = Tuner(p).solve()
    assert r.status is TuneStatus.OPTIMAL, r.constraints
    ms = next(c for c in r.constraints if c.name == "Ms")
    assert ms.value <= 2.0 and ms.active and ms.delay_model == "exact e^{-sT}"
    from maglev_opt.analysis.robustness import robustness
    from maglev_opt.model.loop_model import loop_model

    model = loop_model(p)
    d = closed_form_design(model.plant.mass, model.plant.stiffness, model.plant.current_gain, p.spec.damping, p.spec.bandwidth)
    assert robustness(model.without_delay.loop_gain(d.gains.vector), delay=model.delay).Ms > 2.3
    assert math.isfinite(r.objective) and r.objective > 0


@pytest.fixture(scope="module")
def worksheet_tuned(tmp_path_factory):
    """The default worksheet problem's decentralized controller tuned once through the CLI (JSON, summary and figures)."""
    out = tmp_path_factory.mktemp("tuned")
    import contextlib
    import io

    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        # One start: the claim is the structure's (45 models that one set of gains cannot serve), shown by the check
        # at the point found; the multistart and the feasibility phase's spread are tested on cheaper problems.
        code = main(["tune", str(ROOT / "problems" / "worksheet.toml"), "--json", "--out", str(out),
                     "--set", 'controller.structure="decentralized"', "--set", "tune.starts=1"])
    return code, json.loads(buffer.getvalue()), out


@pytest.mark.slow
def test_worksheet_defaults_with_the_vehicle_modes_are_never_called_optimal_unmet(worksheet_tuned):
    """With the vehicle's modes in the model set (1 nominal + 8 corners, each also at heave, sway, pitch and yaw) the
    decentralized loop does not meet the worksheet's limits (README, "The vehicle in the design"): exit 1, not optimal."""
    code, r, _ = worksheet_tuned
    names = {c["name"] for c in r["constraints"]}
    # Every limit of the problem file is checked at every model of the set.
    assert {"peak gap error, gust", "peak gap error, descent", "Ms", "phase margin", "delay margin"} <= names
    assert {f"peak coil current, {s}" for s in ("gust", "descent", "step", "combined")} <= names
    assert len(r["models"]) == 45 and {m["mode"] for m in r["models"]} == {"module loop", "heave", "sway", "pitch", "yaw"}
    violated = [c for c in r["constraints"] if not c["satisfied"]]
    if code == 0:
        assert r["status"] == "optimal" and not violated
        # Strictly: no limit past its bound, however little, and every margin_to_bound >= 0.
        for c in r["constraints"]:
            assert (c["value"] <= c["bound"]) if c["sense"] == "upper" else (c["value"] >= c["bound"]), c
            assert c["margin_to_bound"] >= 0, c
        # Ki is bounded by the superconductor's ramp rate, not by tune.gain_range.
        assert not any("gain_range" in c["name"] for c in r["constraints"])
    else:
        assert code == 1 and r["status"] != "optimal" and violated


@pytest.fixture(scope="module")
def module_loop_tuned(worksheet_tuner):
    """The module loop at the problem's own 9 models, tuned (optimal: README, "The worksheet's tuning defaults")."""
    result = worksheet_tuner.solve()
    assert result.status.value == "optimal", result.messages
    return result.to_dict()


@pytest.mark.slow
def test_worksheet_force_limit_active_and_nlp_agrees_with_check(module_loop_tuned):
    r = module_loop_tuned
    active = [c for c in r["constraints"] if c["active"]]
    assert active, "some limit binds at the optimum"
    for c in r["constraints"]:
        if c["name"].startswith("peak") and c["value"] > 0.2 * c["bound"]:
            # The NLP's sampled value and the independent exact re-evaluation agree within 1 %.
            assert c["nlp_value"] == pytest.approx(c["value"], rel=0.01), c


@pytest.mark.slow
def test_worksheet_closed_form_breaks_limits_the_tuned_design_meets(worksheet_tuned):
    _, r, out = worksheet_tuned
    broken = {c["name"] for c in r["analytic_check"] if not c["satisfied"]}
    assert {"peak coil current, step", "Ms"} <= broken
    # The check of the closed form is the same check: its Ms agrees with an independent robustness run.
    from maglev_opt.analysis.robustness import robustness
    from maglev_opt.model.loop_model import loop_model
    from maglev_opt.model.magnet import OperatingPoint

    p = load_problem(ROOT / "problems" / "worksheet.toml")
    model = loop_model(p)
    ms = next(c for c in r["analytic_check"] if c["name"] == "Ms")
    f = r["models"][ms["model"]]
    plant = OperatingPoint(model.plant.mass * f["mass_factor"], model.plant.stiffness * f["stiffness_factor"],
                           model.plant.current_gain * f["current_gain_factor"], "corner")
    a = r["analytic"]
    # The check's Ms is the exact-delay one: L without the delay times e^{-jwT}.
    exact = robustness(model.without_delay.loop_gain([a["Ka"], a["Kv"], a["Ki"], a["Kf"]], plant), delay=model.delay)
    assert exact.Ms == pytest.approx(ms["value"], rel=1e-9) and ms["delay_model"] == "exact e^{-sT}"
    for stem in ("design_comparison", "bode", "nyquist"):
        assert (out / f"{stem}.png").stat().st_size > 10_000


@pytest.fixture(scope="module")
def worksheet_tuner():
    return Tuner(load_problem(ROOT / "problems" / "worksheet.toml"))


def _decentralized(objective: str):
    return load_problem(ROOT / "problems" / "worksheet.toml", ['controller.structure="decentralized"', f'tune.objective="{objective}"'])


def test_ise_objective_is_the_quadrature_of_the_gust_response_and_its_gradient_the_differences():
    """tune.objective = "ise_gust": the check's integral of the squared gap error after the gust step, at the closed
    form, against a quadrature of the same loop's modal response (an eigendecomposition, not a Lyapunov equation);
    the NLP's gradient against central differences; the tuned design no worse than the closed form."""
    import scipy.integrate

    from maglev_opt.analysis.check import _ise, time_structure
    from maglev_opt.design.rows import _batches

    tuner = Tuner(_decentralized("ise_gust"))
    rows = tuner.rows()
    closed = rows.param.gains(np.zeros(rows.n_z))
    (A, B, C, _), _ = _batches([("peak", time_structure(tuner.model), tuner.model.loop_parameters)], closed, rows.P[:, :1],
                               tuner.model.loop_parameters)[0]
    force = next(s for s in tuner.limit_spec.scenarios if s.name == "gust").values[0][0]
    lam, V = np.linalg.eig(A[0])
    x_ss = -np.linalg.solve(A[0], B[0][:, 0] * force)
    weights = (C[0][0] @ V) * np.linalg.solve(V, x_ss)  # e(t) = -sum_i w_i exp(lam_i t): the error decays to 0
    squared = lambda t: float(np.sum(weights * np.exp(lam * t)).real) ** 2  # noqa: E731
    edges = [0.0, 1e-3, 1e-2, 0.1, 1.0, 10.0]
    quadrature = sum(scipy.integrate.quad(squared, a, b, limit=400, epsabs=0, epsrel=1e-10)[0] for a, b in zip(edges, edges[1:]))
    value = _ise(A[0], B[0], C[0], force)
    assert value > 0 and value == pytest.approx(quadrature, rel=1e-6)
    assert rows.ise(np.zeros(rows.n_z))[0] == pytest.approx(value, rel=1e-9)
    z = np.array([0.1, -0.05, 0.2])[: rows.n_z]
    _, gradient = rows.ise(z)
    differences = [(rows.ise(z + 1e-6 * e)[0] - rows.ise(z - 1e-6 * e)[0]) / 2e-6 for e in np.eye(rows.n_z)]
    assert gradient == pytest.approx(differences, rel=1e-5)
    result = tuner.solve()
    assert result.status == TuneStatus.OPTIMAL and not result.violated
    assert 0 < result.objective <= value * (1 + 1e-9)


def test_max_decay_rate_multistart_keeps_the_largest_rate():
    """tune.objective = "max_decay_rate" is maximised: the design is the polished start with the largest decay rate,
    at least every converged coarse start's (the multistart once ranked the rates as if they were minimised)."""
    result = Tuner(_decentralized("max_decay_rate")).solve()
    assert result.status == TuneStatus.OPTIMAL and not result.violated
    stats = result.solver["multistart"]
    coarse = [o for o, s in zip(stats["coarse_objectives"], stats["coarse_statuses"]) if o is not None and "success" in s]
    assert coarse and result.objective >= max(coarse) * (1 - 1e-3)
    assert result.objective == max(p["objective"] for p in stats["polished"] if p["status"] == "optimal")


def test_a_limit_missed_only_by_the_checks_widened_tolerance_is_no_infeasibility():
    """The Transrapid's f1_heave on its 4 kHz delay-shifted loop: the optimum holds the combined coil at the bound less
    the stated accuracy, where the check, against Pade-28, knows the value only to ~7e-9 and read a miss of 4e-9;
    every min-max start ended on that edge, and the channel was reported no_feasible_design_found. Re-posed at the
    check's own tolerance, the polish meets every limit strictly: optimal, the coil within its bound."""
    from maglev_opt.design.sampled_tuning import sampling_model
    from maglev_opt.vehicle import channel_set

    problem = load_problem(ROOT / "problems" / "transrapid.toml")
    channel = next(c for c in channel_set(problem).channels if c.name == "f1_heave")
    result = Tuner(problem, model=sampling_model(problem, 4000.0), channel=channel.mode).solve()
    assert result.status == TuneStatus.OPTIMAL and not result.violated
    assert any("widened tolerances" in m for m in result.messages) and result.solver["widened_tolerances"]
    coil = next(c for c in result.constraints if c.name == "peak coil current, combined")
    assert coil.satisfied and coil.value * (1 + coil.value_tolerance) <= coil.bound
