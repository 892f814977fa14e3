"""The normal-conducting magnet (issue #32): its loop beside the hybrid's, its closed form, its limits, its circuit on the
nonlinear magnet, each held to something independent: the hybrid loop with an ideal coil, the characteristic polynomial,
matrix exponentials, and an integration of the circuit equation written here in the current (not the flux) form."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest
import scipy.integrate

from maglev_opt.analysis.check import Posing, time_peaks
from maglev_opt.analysis.limits import time_kinds
from maglev_opt.analysis.responses import ExactPeaks, worksheet_scenarios
from maglev_opt.design.analytic import closed_form_design, closed_form_of
from maglev_opt.design.tuning import Tuner
from maglev_opt.errors import ProblemError
from maglev_opt.linalg import expm_balanced
from maglev_opt.model.closed_loop import LoopStructure, evaluate
from maglev_opt.model.loop_model import loop_model
from maglev_opt.problem import load_problem
from maglev_opt.schema.magnet import MU0
from maglev_opt.vehicle import simulate_nonlinear_module

#: A module of a low-speed urban car (HSST class, values of the order of the published ones; not a reference vehicle:
#: problems/urban.toml is): 1.25 t on one magnet at 8 mm, 300 turns on a 300 V chopper.
URBAN_MODULE = """
[problem]
name = "urban_module"

[model]
mode = "physics"

[plant]
mass = "1250 kg"
nominal_gap = "8 mm"
nominal_ampere_turns = "7.64 kA_turn"

[magnet]
kind = "normal_conducting"
turns = 300
resistance = "1.5 ohm"
voltage_limit = "300 V"
current_limit = "60 A"
saturation_flux_density = "1.5 T"
current_loop_bandwidth = "200 Hz"

[loop]
sensor_bandwidth = "1 kHz"
delay = "0.5 ms"

[spec]
damping = 0.7071
bandwidth = "15 Hz"

[scenarios.gust]
force = "1.2 kN"
horizon = "1 s"

[scenarios.descent]
drop = "0.1 m"
duration = "5 s"
horizon = "6 s"

[scenarios.step]
height = "0.2 mm"
horizon = "1 s"

[constraints]
gust_gap = "2 mm"
descent_gap = "2 mm"
step_gap = "3 mm"
max_sensitivity = 2.0

[uncertainty]
mass_min = 0.8
mass_max = 1.3
stiffness = 0.1
current_gain = 0.1
"""


def urban(tmp_path, *overrides, text=URBAN_MODULE):
    path = tmp_path / "urban_module.toml"
    path.write_text(text)
    return load_problem(path, list(overrides))


def _responses(system, times, inputs=(0, 1)):
    """y(t) of unit steps in each input by the matrix exponential of the augmented system (exact)."""
    n = system.A.shape[0]
    out = []
    for j in inputs:
        M = np.zeros((n + 1, n + 1))
        M[:n, :n], M[:n, n] = system.A, system.B[:, j]
        out.append(np.array([system.C @ expm_balanced(M * t)[:n, n] + system.D[:, j] for t in times]))
    return out


# ------------------------------------------------------------------------------------------------ the loop
@pytest.mark.parametrize("fast", ["current loop", "coil's own L/R"])
def test_a_fast_coil_without_a_voltage_limit_is_the_hybrid_loop_with_an_ideal_coil(tmp_path, fast):
    """wc = 1e9 rad/s (an inner loop of that bandwidth, or a coil of L/R = 1 ns without one): the gap's response to a
    unit gust and a unit guideway step equals the hybrid loop's with an ideal coil to 1e-6 of its peak, and so does
    the magnet's whole current (the hybrid's control coil plus superconductor) after the first instant."""
    keys = ([] if fast == "current loop" else ["magnet.current_loop=false", 'magnet.inductance="1 nH"', 'magnet.resistance="1 ohm"'])
    problem = urban(tmp_path, 'loop.sensor_bandwidth="0 Hz"', 'loop.delay="0 s"', 'magnet.voltage_limit="1e5 V"', *keys)
    model = loop_model(problem)
    if fast == "current loop":  # beyond any key's physical range (1e6 rad/s): the loop's own parameter
        model = dataclasses.replace(model, loop_parameters=(*model.loop_parameters[:3], 1e9, *model.loop_parameters[4:]),
                                    coil=dataclasses.replace(model.coil, current_bandwidth=1e9))
    assert model.current_bandwidth == pytest.approx(1e9, rel=1e-12)
    gains = closed_form_design(model.plant.mass, model.plant.stiffness, model.plant.current_gain, 0.7071, 2 * math.pi * 15).gains.vector
    hybrid = evaluate(LoopStructure(), gains, model.plant.parameters)
    normal = model.closed_loop(gains)
    assert normal.state_names[:4] == ("x", "v", "x3", "flux")
    times = np.linspace(0.0, 1.0, 401)
    for h, n in zip(_responses(hybrid, times), _responses(normal, times)):
        gap_h, gap_n = h[:, 0], n[:, 0]
        assert np.max(np.abs(gap_n - gap_h)) <= 1e-6 * np.max(np.abs(gap_h))
        current_h = h[1:, 1] + h[1:, 2]  # control coil + superconductor
        assert np.max(np.abs(n[1:, 1] - current_h)) <= 1e-6 * np.max(np.abs(current_h))


def test_the_flux_state_is_the_linearized_circuit_with_its_back_emf(tmp_path):
    """The loop's rows against the circuit L0 d(dI)/dt = dV - R dI + L0 (I0/z0) dz/dt differentiated by hand: at a random
    state, the current's rate, the voltage and the flux density agree to rounding."""
    problem = urban(tmp_path, 'loop.sensor_bandwidth="0 Hz"', 'loop.delay="0 s"')
    model = loop_model(problem)
    coil, p = model.coil, model.plant
    gains = closed_form_of(model, 0.7071, 2 * math.pi * 15).gains.vector
    s = model.closed_loop(gains)
    rng = np.random.default_rng(3)
    X, U = rng.normal(size=4) * [1e-4, 1e-3, 1e-5, 10.0], rng.normal(size=2) * [100.0, 1e-4]
    y, xdot = s.C @ X + s.D @ U, s.A @ X + s.B @ U
    out = dict(zip(s.output_names, y))
    N, I0, z0 = coil.turns, coil.bias_current * coil.turns, coil.nominal_gap
    gap_rate = -X[1]  # dz/dt with a still guideway: the magnet's velocity toward the rail closes it
    current = out["coil_ampere_turns"]
    assert current == pytest.approx(X[3] + I0 / z0 * (U[1] - X[0]), rel=1e-12)
    assert p.stiffness / p.current_gain == pytest.approx(I0 / z0, rel=1e-12)  # c = Kz / KIc is the back-EMF's I0 / z0
    # dI/dt from the circuit: L0 dI/dt = dV - R dI + L0 (I0 / z0) dz/dt (per turn).
    di_dt = (out["voltage"] - coil.resistance / N * current) / (coil.inductance / N) + I0 / z0 * gap_rate
    assert di_dt == pytest.approx(xdot[3] + I0 / z0 * gap_rate, rel=1e-9)
    assert out["current_rate"] == pytest.approx(xdot[3], rel=1e-12)
    assert out["flux_density"] == pytest.approx(MU0 / (2 * z0) * X[3], rel=1e-12)
    # The force: m a = Kz (x - g) + KIc dI + Fd = KIc phi + Fd (no stiffness at constant flux).
    assert out["acceleration"] == pytest.approx((p.current_gain * X[3] + U[0]) / p.mass, rel=1e-12)


def test_the_closed_form_places_the_worksheets_poles_and_a_fourth(tmp_path):
    """The quintic's root gives gains whose ideal normal-conducting loop has the poles (s + wOL)(s^2 + 2 zeta wCL s +
    wCL^2)(s + p4) to 1e-12 of the bandwidth, every gain positive; as wc grows it tends to the worksheet's closed form."""
    problem = urban(tmp_path)
    model = loop_model(problem)
    p = model.plant
    w_cl, zeta = problem.spec.bandwidth, problem.spec.damping
    target = np.polymul([1, p.omega_ol], [1, 2 * zeta * w_cl, w_cl**2])
    last = None
    for wc in (2 * math.pi * 50, 2 * math.pi * 200, 1e4, 1e6):
        design = closed_form_design(p.mass, p.stiffness, p.current_gain, zeta, w_cl, wc)
        assert min(design.gains.vector) > 0 and design.fourth_pole > 0
        ideal = model.ideal
        loop = (0.0, 0.0, 0.0, wc, *ideal.loop_parameters[4:])
        A = evaluate(ideal.structure, design.gains.vector, p.parameters, loop).A
        want = np.sort_complex(np.roots(np.polymul(target, [1, design.fourth_pole])))
        assert np.max(np.abs(np.sort_complex(np.linalg.eigvals(A)) - want)) <= 1e-12 * max(w_cl, design.fourth_pole)
        last = design
    hybrid = closed_form_design(p.mass, p.stiffness, p.current_gain, zeta, w_cl)
    assert last.gains.vector == pytest.approx(hybrid.gains.vector, rel=2e-4)  # the fourth pole ~ 2.5 wc away
    with pytest.raises(Exception, match="current's bandwidth"):
        closed_form_design(p.mass, p.stiffness, p.current_gain, zeta, w_cl, 0.2 * w_cl)


def test_the_tuner_posed_with_the_spec_finds_the_normal_conducting_closed_form(tmp_path):
    """tune.closed_form on the normal-conducting loop: IPOPT on the characteristic polynomial's coefficients (a fifth
    variable, the fourth pole) lands on the quintic's root, the closed form, to 1e-8."""
    problem = urban(tmp_path, "tune.closed_form=true")
    tuner = Tuner(problem)
    result = tuner.solve()
    design = closed_form_of(loop_model(problem), problem.spec.damping, problem.spec.bandwidth)
    assert result.status.value == "optimal"
    assert result.gains.vector == pytest.approx(design.gains.vector, rel=1e-8)


# ------------------------------------------------------------------------------------------------ limits and peaks
def test_the_limits_are_the_magnets_own_and_their_bounds_the_headroom(tmp_path):
    problem = urban(tmp_path)
    spec = Posing.of(problem).spec
    coil = loop_model(problem).coil
    kinds = {i.key.kind for i in spec.items}
    assert {"current_swing", "voltage", "flux_density", "current_rate", "gap_error"} <= kinds
    assert not kinds & {"coil_current", "sc_ramp_rate"}  # no control coil, no superconductor
    bound = {i.key.kind: i.bound for i in spec.items if i.key.scenario == "gust"}
    N, I0 = coil.turns, coil.bias_current
    # the tighter side of 0 <= I <= I_max: here the zero current (I0 = 25.5 A of 60 A)
    assert I0 < 60.0 - I0 and bound["current_swing"] == pytest.approx(N * I0, rel=1e-15)
    assert bound["voltage"] == pytest.approx(300.0 - 1.5 * I0, rel=1e-15)
    assert bound["flux_density"] == pytest.approx(1.5 - MU0 * N * I0 / (2 * 0.008), rel=1e-12)
    smallest = 0.008 - 3e-3  # the largest gap limit (the step's)
    assert bound["current_rate"] == pytest.approx(N * (300.0 - 1.5 * 60.0) / (coil.inductance * 0.008 / smallest), rel=1e-12)
    assert coil.inductance == pytest.approx(2 * problem.plant.magnet_at_rest()[3] * N**2 / 0.008, rel=1e-15)  # 2 K N^2 / z0


def test_the_peaks_of_every_limited_output_are_the_matrix_exponential_peaks(tmp_path):
    """The check's peaks (sums over the eigenbasis, Newton-refined) of the five normal-conducting outputs against sampled
    and refined matrix exponentials on the same loop (no delay: every row is given where it is), 1e-9."""
    problem = urban(tmp_path, 'loop.delay="0 s"')
    model = loop_model(problem)
    gains = closed_form_of(model, problem.spec.damping, problem.spec.bandwidth).gains.vector
    scenarios = worksheet_scenarios(problem)
    found = time_peaks(model, gains, np.array(model.plant.parameters)[:, None], list(scenarios.values()))
    from maglev_opt.model.closed_loop import StateSpace, peak_loop_function

    s = model.structure
    A, B, C, D = (np.array(M, dtype=float) for M in peak_loop_function(s)(gains, model.plant.parameters, list(model.loop_parameters)))
    system = StateSpace(A, B, C, D, s.state_names, output_names=s.peak_outputs)
    for scenario in scenarios.values():
        for o, kind in enumerate(time_kinds(s)):
            best = max(abs(ExactPeaks(system, s.peak_outputs, samples_per_second=1e5 if v.horizon < 2 else 2e4).peaks(v)[s.peak_outputs[o]][1])
                        for v in (scenario, *scenario.variants))
            assert found.value[(scenario.name, kind)][0] == pytest.approx(best, rel=1e-9), (scenario.name, kind)


def test_the_robust_certificate_covers_the_box_on_the_back_emf_polytope(tmp_path):
    """A is affine in (KIc/m, Kz/KIc) on the normal-conducting loop: the vertex hull holds every loop of the box to
    rounding (the hybrid's (Kz/D, KIc/D) would leave it by 0.7)."""
    from maglev_opt.certify.polytope import LoopFamily
    from maglev_opt.model.uncertainty import UncertaintyBox

    problem = urban(tmp_path)
    model = loop_model(problem)
    gains = closed_form_of(model, problem.spec.damping, problem.spec.bandwidth).gains.vector
    box = UncertaintyBox.from_uncertainty(problem.section("uncertainty"), coil_lag=False)
    poly = LoopFamily(model, gains).polytope(box)
    assert poly.theta_names == ("KIc/D", "Kz/KIc") and poly.valid
    assert poly.residual <= 1e-9


# ------------------------------------------------------------------------------------------------ the circuit
def _independent_module(problem, gains, scenario, t_eval):
    """The module on the nonlinear magnet written here in the current form: L(z) dI/dt = V - R I - I L'(z) dz/dt,
    L = L0 z0 / z, F = K (N I)^2 / z^2, the law e = g - x - Kv v - Ka a, x3' = Ki e, Ic = I0 + Kf (e + x3) / N clipped to
    [0, I_max], V = R I + L0 wc (Ic - I) clipped to +-V_max (no sensor filter, no delay). A still guideway."""
    model = loop_model(problem)
    coil, p = model.coil, model.plant
    Ka, Kv, Ki, Kf = gains
    N, R, L0, I0, wc = coil.turns, coil.resistance, coil.inductance, coil.bias_current, coil.current_bandwidth
    m, K, z0, F0 = p.mass, p.magnet_constant, p.gap, p.force
    Fd = float(scenario.values[1][0]) if len(scenario.times) > 1 else 0.0

    def rhs(t, y):
        x, v, x3, current = y
        z = z0 - x
        a = (K * (N * current) ** 2 / z**2 - F0 + Fd) / m
        e = -x - Kv * v - Ka * a
        command = min(max(I0 + Kf * (e + x3) / N, 0.0), coil.current_limit)
        voltage = min(max(R * current + L0 * wc * (command - current), -coil.voltage_limit), coil.voltage_limit)
        L, dL = L0 * z0 / z, -L0 * z0 / z**2
        return [v, a, Ki * e, (voltage - R * current - current * dL * (-v)) / L]

    sol = scipy.integrate.solve_ivp(rhs, (0.0, float(t_eval[-1])), [0.0, 0.0, 0.0, I0], method="Radau", t_eval=t_eval,
                                    rtol=1e-11, atol=[1e-14, 1e-12, 1e-14, 1e-10], max_step=1e-3)
    assert sol.success
    x, _, _, current = sol.y
    return z0 - x, current


def test_a_voltage_saturated_gust_matches_an_independent_integration_of_the_circuit(tmp_path):
    """A gust of 3 kN (a quarter of the magnet's load) drives the chopper to its 300 V: the module's flux-linkage
    integration and the current-form integration above agree on the peak gap and the peak current to 1e-6."""
    problem = urban(tmp_path, 'loop.sensor_bandwidth="0 Hz"', 'loop.delay="0 s"', 'scenarios.gust.force="3 kN"',
                    'scenarios.gust.horizon="0.3 s"')
    model = loop_model(problem)
    gains = closed_form_of(model, problem.spec.damping, problem.spec.bandwidth).gains.vector
    gust = worksheet_scenarios(problem)["gust"]
    run = simulate_nonlinear_module(model.structure, gains, model.plant, model.loop_parameters, gust, 0.0, coil=model.coil,
                                    samples=6000)
    assert run.passed and run.saturated
    assert np.max(np.abs(run.voltage)) == pytest.approx(300.0, rel=1e-12)  # the chopper at its limit
    gap, current = _independent_module(problem, gains, gust, run.t)
    assert np.min(run.gap) == pytest.approx(np.min(gap), rel=1e-6)
    assert np.max(np.abs(run.gap - model.plant.gap)) == pytest.approx(np.max(np.abs(gap - model.plant.gap)), rel=1e-6)
    I0 = model.coil.bias_current  # the gust pushes toward the rail: the current falls from I0, its peak swing is below
    assert np.max(np.abs(run.current - I0)) == pytest.approx(np.max(np.abs(current - I0)), rel=1e-6)
    assert np.max(np.abs(run.current - I0)) > 0.1 * I0  # a swing worth comparing (15 % of I0), not the start
    assert np.max(np.abs(run.current - current)) <= 1e-6 * np.max(current)


def test_a_small_gust_on_the_circuit_is_the_linear_loop(tmp_path):
    """At 20 N (1.6e-3 of the preload) the nonlinear circuit, with the problem's sensor filter and delay, is the linear
    loop: the gap, the voltage and the current at every sample within 1e-3 of their peaks (measured 4-6e-4: the force
    law's curvature; a smaller gust drowns in the integrator's absolute tolerance on the controller's states)."""
    problem = urban(tmp_path, 'scenarios.gust.force="20 N"', 'scenarios.gust.horizon="0.2 s"')
    model = loop_model(problem)
    gains = closed_form_of(model, problem.spec.damping, problem.spec.bandwidth).gains.vector
    gust = worksheet_scenarios(problem)["gust"]
    run = simulate_nonlinear_module(model.structure, gains, model.plant, model.loop_parameters, gust, 0.0, coil=model.coil,
                                    samples=400)
    linear = model.closed_loop(gains)
    (y,) = _responses(linear, run.t[1:], inputs=(0,))
    rows = {name: y[:, i] * 20.0 for i, name in enumerate(linear.output_names)}  # per newton of gust
    for got, want in ((run.gap[1:] - model.plant.gap, rows["gap_error"]), (run.voltage[1:] - model.coil.bias_voltage, rows["voltage"]),
                      (run.coil[1:], rows["coil_ampere_turns"])):
        assert np.max(np.abs(got - want)) <= 1e-3 * np.max(np.abs(want))


def test_the_python_api_simulates_the_circuit_with_its_units(tmp_path):
    """mo.simulate: the linear loop's voltage, flux density and current rate, and the nonlinear module's chopper voltage
    (at its 300 V on the 1.2 kN gust), each with its SI unit."""
    import maglev_opt as mo

    problem = urban(tmp_path)
    linear = mo.simulate(problem, "analytic", "gust")
    assert {"voltage", "flux_density", "current_rate"} <= set(linear.signals)
    assert (linear.units["voltage"], linear.units["flux_density"], linear.units["current_rate"]) == ("V", "T", "A/s")
    run = mo.simulate(problem, "analytic", "gust", nonlinear=True)
    assert run.units["voltage"] == "V" and run.units["current"] == "A"
    assert np.max(np.abs(run.signals["voltage"])) == pytest.approx(300.0, rel=1e-12)


# ------------------------------------------------------------------------------------------------ the sweep
def test_a_sweep_over_the_gap_moves_the_coil_with_it(tmp_path):
    """Three gaps, 6 to 10 mm: each point's closed form (the fourth pole's placement on that gap's coil: L0 and B0 move
    with z0) and its gust peak are those of the module posed at that gap in its own problem file (the analytic job);
    and tune.closed_form at each point lands on that closed form (1e-8)."""
    from maglev_opt.jobs.analytic import analytic_study
    from maglev_opt.sweep import read_table, run_sweep

    text = URBAN_MODULE + """
[sweep]
nominal_gap_from = "6 mm"
nominal_gap_to = "10 mm"
nominal_gap_points = 3
tuning = "closed_form"
certificate = false
"""
    problem = urban(tmp_path, text=text)
    result = run_sweep(problem, tmp_path / "out", plots=False)
    names, rows = read_table(result.database)
    rows = [dict(zip(names, r)) for r in rows]
    assert len(rows) == 3
    inductances = set()
    for row in sorted(rows, key=lambda r: r["nominal_gap"]):
        own = urban(tmp_path, f'plant.nominal_gap="{row["nominal_gap"]!r} m"')
        study = analytic_study(own)
        inductances.add(round(loop_model(own).coil.inductance, 12))
        for g in ("Ka", "Kv", "Ki", "Kf"):
            assert row[f"cf_{g}"] == pytest.approx(getattr(study.design.gains, g), rel=1e-12), (row["nominal_gap"], g)
            assert row[f"tuned_{g}"] == pytest.approx(row[f"cf_{g}"], rel=1e-8), (row["nominal_gap"], g)
        assert row["tuned_status"] == "optimal", row["message"]
    assert len(inductances) == 3  # the coil moved with the gap


# ------------------------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("change, key", [
    ('magnet.kind="hybrid"\nmagnet.turns=10', "magnet.turns"),
    ('magnet.turns=0', "magnet.turns"),
    ('loop.coil_time_constant="1 ms"', "loop.coil_time_constant"),
    ('limits.coil_ampere_turns="5 kA_turn"', "limits.coil_ampere_turns"),
    ('magnet.voltage_limit="80 V"', "magnet.voltage_limit"),  # below R I_max = 90 V
    ('magnet.current_limit="20 A"', "magnet.current_limit"),  # below I0 = 25.5 A
    ('magnet.saturation_flux_density="0.5 T"', "magnet.saturation_flux_density"),  # below B0 = 0.6 T
    ('magnet.resistance="2 V"', "magnet.resistance"),
])
def test_bad_magnet_data_is_one_line_naming_the_key(tmp_path, change, key):
    overrides = change.split("\n")
    with pytest.raises(ProblemError) as err:
        urban(tmp_path, *overrides)
    assert err.value.key == key and "\n" not in str(err.value)


def test_the_magnet_count_is_the_cars_lifting_magnets(tmp_path):
    """problems/urban.toml's 20 magnets: another count would give each magnet a coil for another share of the load."""
    from problems import ROOT

    with pytest.raises(ProblemError) as err:
        load_problem(ROOT / "problems" / "urban.toml", ["magnet.count=19"])
    assert err.value.key == "magnet.count" and "20 lifting" in str(err.value)


def test_worksheet_mode_is_the_hybrid_magnet(tmp_path):
    text = URBAN_MODULE.replace('nominal_ampere_turns = "7.64 kA_turn"', 'stiffness = "3e6 N/m"\ncurrent_gain = "3.2 N/A"')
    with pytest.raises(ProblemError) as err:
        urban(tmp_path, 'model.mode="worksheet"', text=text)
    assert err.value.key == "magnet.kind"


def test_the_cli_refuses_a_hybrid_key_on_a_normal_conducting_magnet_with_exit_2(tmp_path):
    path = tmp_path / "urban_module.toml"
    path.write_text(URBAN_MODULE)
    out = subprocess.run([sys.executable, "-m", "maglev_opt", "analytic", str(path), "--set", 'limits.superconductor_ramp_rate="1 kA_turn/s"'],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "limits.superconductor_ramp_rate" in lines[0] and "fix:" in lines[0]
