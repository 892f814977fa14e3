"""The committed third reference vehicle (results/urban, `make results`): a low-speed urban car of 20 normal-conducting
magnets on 5 modules (issue #32), checked against its problem file and recomputed where that is cheap.

The committed run took about 2.6 minutes on 2 cores (the vehicle stage and the 33 assumed values' sensitivities are most
of it), too long for the suite's reference comparison (tests/test_run_report.py, LONG_RUNS); these tests check what it
wrote: that it is the committed problem's, every stage green, the car's eigenvalues rebuilt from the committed gains, the
magnet's own limits at every magnet with the voltage and current limits shown and the binding one named.
"""

from __future__ import annotations

import pytest

from problems import ROOT, assert_committed_poles, committed_car, committed_run

PROBLEM = ROOT / "problems" / "urban.toml"


@pytest.fixture(scope="module")
def committed():
    return committed_run("urban")


def test_the_results_are_the_committed_problems_and_every_stage_is_green(committed):
    from maglev_opt.problem import load_problem

    summary, _ = committed
    assert summary["problem"]["digest"] == load_problem(PROBLEM).digest()
    assert summary["status"] == "verified" and summary["exit_code"] == 0
    assert {k: v["status"] for k, v in summary["stages"].items()} == {
        "analytic": "ok", "tune": "ok", "robustness": "ok", "certificate": "ok", "vehicle": "ok", "sweep": "skipped", "export": "skipped"}
    assert summary["problem"]["magnet"]["kind"] == "normal_conducting"


def test_the_cars_eigenvalues_are_those_of_the_committed_gains(committed):
    """The judged (tuned, modal) design's gains rebuilt into the 140-state normal-conducting car: its poles."""
    summary, _ = committed
    assert summary["vehicle_choice"]["design"] == "tuned"
    v, car, model = committed_car(summary, PROBLEM)
    assert v["states"] == car.A.shape[0] == 2 * 30 + 15 * (model.structure.controller.n_states - 2) + 20
    assert_committed_poles(v, car)


def test_the_magnets_own_limits_are_read_at_every_magnet_and_the_report_names_the_binding_one(committed):
    """The current, voltage, flux and current-rate limits (no control coil, no superconductor) in every channel's tuning
    and at every magnet of the car; the report shows the voltage and current limits, and the tuning's binding one."""
    summary, html = committed
    kinds = {c["key"]["kind"] for c in summary["tune"]["constraints"]}
    assert {"current_swing", "voltage", "flux_density", "current_rate"} <= kinds and not {"coil_current", "sc_ramp_rate"} & kinds
    car = summary["vehicle"]["tuned"]["limits"]
    assert {c["key"]["kind"] for c in car} >= {"current_swing", "voltage", "flux_density", "current_rate", "gap_error"}
    assert all(c["satisfied"] for c in car)
    binding = [c for c in summary["tune"]["constraints"] if c.get("active")]
    assert any(c["key"]["kind"] == "current_rate" for c in binding)
    for label in ("peak chopper voltage swing (V_max - R I0)", "peak current swing (I_max - I0)", "peak current rate"):
        assert label in html
    assert "control coil" not in html and "superconduct" not in html.lower()
