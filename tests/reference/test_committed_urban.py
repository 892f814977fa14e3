"""The committed third reference vehicle (results/urban, `make results`): a low-speed urban car of 20 normal-conducting
magnets on 5 modules (issue #32), checked against its problem file and recomputed where that is cheap.

The committed run took about 6 minutes on 2 cores (the vehicle stage with the 34 assumed values' sensitivities, and the
export at 4 kHz), too long for the suite's reference comparison (tests/test_run_report.py, LONG_RUNS); these tests check
what it wrote: that it is the committed problem's, every stage green, the car's eigenvalues rebuilt from the committed
gains, the magnet's own limits at every magnet with the voltage and current limits shown and the binding one named, and
the digital controller: the chopper's law, its C proven equal to it, its eigenvalues and sampled limits recomputed.
"""

from __future__ import annotations

from html import escape

import pytest

from problems import ROOT, assert_committed_poles, assert_committed_sampled_limits, committed_car, committed_run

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
        "analytic": "ok", "tune": "ok", "robustness": "ok", "certificate": "ok", "vehicle": "ok", "sweep": "skipped", "export": "ok"}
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
    for label in ("peak chopper voltage swing (V_max - R I0)", "peak current swing (0 <= I <= I_max)", "peak current rate"):
        assert escape(label) in html, label
    assert "control coil" not in html and "superconduct" not in html.lower()


def test_the_digital_controller_is_the_chopper_law_and_the_c_is_proven_equal_to_it(committed):
    """The export at 4 kHz: the C holds each magnet's current command for the chopper's own current loop (no control coil,
    no superconducting command), every limit decided here from value, bound and sense alone (the spectral radius strictly
    inside the unit circle), the magnet's own limits at every channel's sampled loop and at every magnet of the car, the
    double C equal to the Python law (0) and the float C to its float32 law."""
    import json

    summary, _ = committed
    ex = summary["export"]
    assert ex["status"] == "ok" and ex["sample_rate_hz"] == 4000.0 and ex["structure"] == "modal"
    assert ex["law"]["chopper"]["current_loop"] is True and ex["law"]["coil_limit"] is None  # +inf: no control coil
    for row in ex["limits"]:
        ok = row["value"] < row["bound"] if row["name"].endswith("spectral_radius") else (
            row["value"] <= row["bound"] if row["sense"] == "upper" else row["value"] >= row["bound"])
        assert ok and row["satisfied"], row
    kinds = {r["key"]["kind"] for r in ex["limits"]}
    assert {"current_swing", "voltage", "flux_density", "current_rate"} <= kinds and not {"coil_current", "sc_ramp_rate"} & kinds
    assert any(r["name"].startswith("car (linear)") and r["key"]["kind"] == "current_rate" for r in ex["limits"])
    host = ex["host"]
    assert host["status"] == "passed" and host["max_relative_error"] == 0.0 and host["car"]["max_relative_error"] == 0.0
    assert all(row["float_vs_python_float32"] == 0.0 for row in host["scenarios"].values())
    assert ex["target"]["status"] in ("passed", "skipped") and (ex["target"]["status"] == "skipped" or ex["target"]["max_ulp"] == 0)
    readme = (ROOT / "results" / "urban" / "export" / "README.md").read_text()
    assert "casadi_real current[20], casadi_real integral[20]" in readme and "sc[" not in readme and "20 magnets" in readme
    controller = json.loads((ROOT / "results" / "urban" / "export" / "controller.json").read_text())
    assert controller["exported"] == ex["exported"] and controller["gains"] == ex["gains"]


def test_the_discrete_eigenvalues_are_those_of_the_committed_closed_loop_matrices(committed):
    import json

    import numpy as np

    summary, _ = committed
    controller = json.loads((ROOT / "results" / "urban" / "export" / "controller.json").read_text())
    for name, ch in summary["export"]["channels"].items():
        loop = controller["channel_loops"][name]
        assert loop["analog"]["inputs"] == ["chopper_command", "Fd", "g"] and "flux" in loop["analog"]["states"]
        found = np.sort(np.abs(np.linalg.eigvals(np.array(loop["closed_loop"]["A"]))))
        stored = np.array(sorted(e["abs"] for e in ch["eigenvalues"]))
        cluster = stored < 1e-2  # a nearly defective block near z = 0 moves with the LAPACK build (as worksheet_4khz's)
        assert np.allclose(found[~cluster], stored[~cluster], rtol=1e-9, atol=1e-12), name
        assert ch["spectral_radius"] == pytest.approx(found[-1], rel=1e-12) and ch["spectral_radius"] < 1


@pytest.mark.slow
def test_the_sampled_limits_recomputed_from_the_committed_gains(committed):
    """Every channel's exported gains on its own sampled loop (the chopper's), every model of its set: the committed rows."""
    summary, _ = committed
    assert_committed_sampled_limits(ROOT / "results" / "urban", summary)
