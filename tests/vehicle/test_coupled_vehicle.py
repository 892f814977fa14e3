"""The coupled rigid-body vehicle: controller taken from the module description, canted geometry, recovery, lift."""

import math

import numpy as np
import pytest

from maglev_opt.analysis.responses import Scenario, simulate
from maglev_opt.design.analytic import closed_form_design
from maglev_opt.model.closed_loop import LoopStructure, evaluate
from maglev_opt.problem import load_problem
from maglev_opt.vehicle import canted_geometry, coupled_vehicle, worksheet_layout
from problems import KIC, KZ, MASS, ROOT, module_study

VEHICLE = ROOT / "problems" / "vehicle.toml"
GAINS = closed_form_design(MASS, KZ, KIC, 2**-0.5, 20 * math.pi).gains.vector


@pytest.mark.parametrize("loop", [(0.0, 0.0, 0.0), (0.005, 2 * math.pi * 200, 0.001)])
def test_one_module_on_a_point_mass_is_the_module_loop(loop):
    structure = LoopStructure.physics(*loop)
    one = coupled_vehicle(structure, GAINS, list(loop), [KZ, KIC], [[MASS]], [[1.0]], [[0.0]], [[0.0]], [[1.0, 0.0]], ("x",), ("Fd", "Fy"),
                          passive_rail=[[0.0]])
    ref = evaluate(structure, GAINS, [MASS, KZ, KIC], list(loop))
    np.testing.assert_allclose(np.sort_complex(one.poles), np.sort_complex(ref.poles), rtol=1e-8)
    gust = Scenario("gust", (0.0, 0.5), ((1e4, 0.0, 0.0), (1e4, 0.0, 0.0)))
    mine = simulate(one, gust).peak("gap_error_1")[1]
    theirs = simulate(ref, Scenario("gust", (0.0, 0.5), ((1e4, 0.0), (1e4, 0.0)))).peak("gap_error")[1]
    assert mine == pytest.approx(theirs, rel=1e-7)


def test_roll_leaves_every_gap_unchanged():
    geo = canted_geometry(worksheet_layout(17.3, 3.5, 1.75), math.radians(35), 1.2)
    assert np.abs(geo.axis_rows[:, 2]).max() < 1e-12
    # Magnet axes are unit vectors and pass through the centre of mass (so roll moves each magnet across its rail only).
    np.testing.assert_allclose(np.linalg.norm(geo.axes, axis=1), 1.0)
    for r, n in zip(geo.positions, geo.axes):
        assert abs(r[1] * n[2] - r[2] * n[1]) < 1e-12  # r parallel to n in the cross-section


@pytest.fixture(scope="module")
def study():
    # 10 s: the lightly damped passive roll (decay ~0.9 1/s) rings on after sway and yaw are back.
    return module_study(load_problem(VEHICLE, ['vehicle.horizon="10 s"']), monte_carlo=False, nonlinear_scenarios=())


def test_lateral_gust_recovers_in_sway_and_yaw(study):
    lateral = study.motions["lateral_gust"]
    for name in ("y", "psi"):
        assert lateral[name]["peak"] > 0
        assert abs(lateral[name]["final"]) < 1e-3 * lateral[name]["peak"], name
    # The gap errors, not a stiffness, bring it back: every module's gap returns to nominal.
    r = study.responses["lateral_gust"]
    final = r.exact(r.scenario.horizon)
    gaps = [final[r.system.output_names.index(f"gap_error_{i + 1}")] for i in range(12)]
    assert np.abs(gaps).max() < 1e-3 * abs(r.peak("gap_error_1")[1])


def test_left_and_right_in_unison_give_lift(study):
    lift = study.lift
    assert lift["heave_per_gap"] == pytest.approx(1 / math.cos(math.radians(35)), rel=1e-9)
    assert abs(lift["sway_per_gap"]) < 1e-9


def test_vertical_gust_heave_matches_module_loop_order(study):
    """A 10,000 lbf gust on the whole car: heave of the order of the module's 0.00142 in gap error."""
    z = study.motions["gust"]["z"]["peak"] / 0.0254
    assert 0.0005 < z < 0.005
    assert study.motions["gust"]["y"]["peak"] < 1e-9 * study.motions["gust"]["z"]["peak"]


def test_full_coupled_loop_is_certified(study):
    cert = study.certificate
    assert cert["certified"] is True
    marginal = study.stability["marginal_modes"]
    assert marginal["count"] == 8  # 12 integrators, 4 body motions the gaps see
    poles = study.vehicle.poles
    stable = poles[np.abs(poles) > 1e-8]
    assert np.sum(np.abs(poles) <= 1e-8) == 8
    assert 0 < cert["decay_rate"] <= -stable.real.max() * (1 + 1e-9)
    assert study.stability["spectral_abscissa"] == pytest.approx(stable.real.max(), rel=1e-6)


def test_marginal_modes_are_seen_only_in_the_superconducting_currents_and_drift(study):
    """A rail offset under one module only: the gaps settle, the modules' integrators ramp against each other."""
    marginal = study.stability["marginal_modes"]
    assert marginal["seen_in"] == {"gap errors": False, "body motions": False, "control-coil currents": False,
                                   "superconducting-coil currents": True}
    drift = marginal["drift_offset_module_1"]
    # Cross-check on the full 22-state loop by the exact response: the SC current's slope and the gap's steady error.
    offset = 1e-3
    u = tuple(offset if name == "g1" else 0.0 for name in study.vehicle.input_names)
    r = simulate(study.vehicle, Scenario("offset", (0.0, 30.0), (u, u)), samples_per_second=20.0)
    names = study.vehicle.output_names
    late, later = r.exact(28.0), r.exact(30.0)
    slope = (later[names.index("sc_1")] - late[names.index("sc_1")]) / 2.0
    assert slope == pytest.approx(drift["sc_ampere_turn_rate_per_offset"][0] * offset, rel=1e-6)
    assert later[names.index("gap_error_1")] == pytest.approx(drift["steady_gap_error_1_per_offset"] * offset, rel=1e-6)
    assert abs(slope) > 1e3  # kA-turn per second per mm: no rigid motion of the car can follow that rail


def test_descent_reports_the_gap_error_not_the_absolute_heave(study):
    descent = study.motions["descent"]
    cos = math.cos(math.radians(35))
    assert descent["z"]["peak"] > 100 * descent["z_rel"]["peak"]  # the body follows the guideway down
    # In pure heave, each magnet's gap error is the relative heave projected onto its canted axis.
    assert descent["gaps"]["peak"] == pytest.approx(cos * descent["z_rel"]["peak"], rel=1e-6)


def test_no_warning_from_the_marginal_modes():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        module_study(load_problem(VEHICLE), monte_carlo=False, nonlinear_scenarios=())


def test_ideal_stability_is_not_a_given():
    """Without the roll damper the sway-roll coupling of this geometry is unstable: the certificate says so."""
    problem = load_problem(VEHICLE, ["vehicle.roll_damping=0.0"])
    s = module_study(problem, monte_carlo=False, nonlinear_scenarios=())
    assert s.certificate["certified"] is False
    assert s.vehicle.spectral_abscissa > 0
