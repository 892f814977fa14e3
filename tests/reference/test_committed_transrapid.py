"""The committed second reference vehicle (results/transrapid, `make results`): a Transrapid-type section on levitation
frames, checked against its problem file and recomputed where that is cheap.

The committed run took about 14 minutes (856 s on 2 cores: tune 16 s, vehicle 65 s for the 150-state car, export
741 s for 20 channels); these tests check what it wrote: that it is the committed problem's, the car's eigenvalues rebuilt from the committed gains, the
derived channels, the frame-body ride trade and the assumed values in the report.
"""

from __future__ import annotations

import pytest

from problems import ROOT, assert_committed_poles, committed_car, committed_run

PROBLEM = ROOT / "problems" / "transrapid.toml"


@pytest.fixture(scope="module")
def committed():
    return committed_run("transrapid")


def test_the_results_are_the_committed_problems(committed):
    from maglev_opt.problem import load_problem

    summary, _ = committed
    assert summary["problem"]["digest"] == load_problem(PROBLEM).digest()


def test_the_channels_are_the_layouts_and_alike_frames_are_tuned_once(committed):
    summary, _ = committed
    channels = summary["tune"]["channels"]
    assert sorted(channels) == sorted(f"f{k}_{m}" for k in range(1, 5) for m in ("heave", "sway", "roll", "pitch", "yaw"))
    warm = {name: c.get("warm_started_from") for name, c in channels.items()}
    assert all(warm[f"f1_{m}"] is None for m in ("heave", "sway", "pitch", "yaw"))
    assert all(warm[n] in (None, "f1_" + n.split("_", 1)[1]) for n in warm)


def test_the_cars_eigenvalues_are_those_of_the_committed_gains(committed):
    """The judged design's gains, per channel, rebuilt into the coupled car by the code: the committed spectral abscissa."""
    summary, _ = committed
    v, car, _ = committed_car(summary, PROBLEM)
    assert v["form"] == "coupled body and 4 levitation frames" and v["states"] == car.A.shape[0]
    assert_committed_poles(v, car)


def test_the_report_shows_the_frame_body_trade_and_every_assumed_value(committed):
    summary, html = committed
    design = summary["vehicle_choice"]["design"]
    trade = summary["vehicle"][design]["ride"]["frame_body_trade"]["points"]
    stable = [p for p in trade if p["stable"]]
    assert len(stable) >= 2
    assert all(a["rms_gap_error"] > b["rms_gap_error"] and a["weighted_rms_body_acceleration"] < b["weighted_rms_body_acceleration"]
               for a, b in zip(stable, stable[1:]))
    assert "Frame gap error against body acceleration" in html
    for entry in summary["problem"]["assumed"]:
        assert f"<code>{entry['key']}</code>" in html
    assert len(summary["problem"]["assumed"]) >= 25


def test_the_judged_design_is_the_problems_own_controllers(committed):
    """A modal problem is judged on a modal design: the tuned one when its tuning is verified, else the modal closed form
    (never the decentralized closed form shown beside it, which puts one set of gains on support and guidance magnets)."""
    summary, _ = committed
    choice = summary["vehicle_choice"]
    if summary["stages"]["tune"]["status"] == "ok":
        assert choice["design"] == "tuned"
    else:
        assert choice["design"] == "analytic_modal" and "modal controller" in choice["reason"]
    assert summary["vehicle"][choice["design"]]["structure"] == "modal"


def test_a_stable_car_names_no_unstable_mode(committed):
    """The verdict is the whole 150-state loop's: a stable design lists no unstable mode. The lateral group's mode loop
    alone (the couplings between modes left out) is unstable in the tuned design; it is listed apart, as that."""
    summary, _ = committed
    for name, v in summary["vehicle"].items():
        if not isinstance(v, dict) or "stability" not in v:
            continue
        stability = v["stability"]
        alone = [m["name"] for m in v["modes"]["modes"] if m["spectral_abscissa"] >= 0]
        if stability["stable"]:
            assert stability["spectral_abscissa"] < 0 and stability["unstable_modes"] == [], name
            assert stability.get("mode_loops_unstable_alone", {}).get("modes", []) == alone, name
        else:
            assert stability["spectral_abscissa"] >= 0 and stability["unstable_modes"] == alone, name
    judged = summary["vehicle"][summary["vehicle_choice"]["design"]]["stability"]
    assert judged["stable"] and judged["mode_loops_unstable_alone"]["modes"], "the case this guards: a stable car, a lone mode loop unstable"


def test_the_air_springs_set_the_slowest_mode_not_the_roll_damping(committed):
    """The car's slowest pair is the body's sway and roll on its air springs (the body carries no magnets): the report
    names them, from the mode's own eigenvector, and never the worksheet car's roll damping."""
    summary, html = committed
    design = summary["vehicle_choice"]["design"]
    origin = summary["vehicle"][design]["certificate"]["decay_rate_origin"]
    assert origin["held_by"]["the air springs"] > 0.99 and origin["damped_by"]["the air springs' dampers"] > 0.99
    assert "held by the air springs" in origin["why"] and "roll damping" not in origin["why"]
    assert "held by the air springs" in html


def test_the_sensitivity_ranks_the_air_springs_above_the_roll_damping(committed):
    """Every assumed value carries its sensitivities, ranked by influence; the air springs' height and dampers move the
    decay rate, the roll damping does not (its entry reads ~1e-10), and the decay rate at spring_height = 0 m is the
    independent rebuild's 0.311 1/s (issue #31)."""
    summary, html = committed
    entries = summary["assumptions"]
    assert len(entries) == len(summary["problem"]["assumed"]) and all(e["sensitivities"] for e in entries)
    rank = {e["key"]: i for i, e in enumerate(entries)}
    for key in ("vehicle.frames.spring_height", "vehicle.frames.lateral_damping", "vehicle.frames.vertical_damping"):
        assert rank[key] < rank["vehicle.roll_damping"], key
    influences = [e["sensitivities"]["influence"] for e in entries if e["sensitivities"]["influence"] is not None]
    assert influences == sorted(influences, reverse=True)
    height = next(e for e in entries if e["key"] == "vehicle.frames.spring_height")["sensitivities"]
    low = next(p for p in height["points"] if p["value"] == "0 m")
    assert low["metrics"]["decay_rate"] == pytest.approx(0.311, abs=1e-3)
    roll = next(e for e in entries if e["key"] == "vehicle.roll_damping")["sensitivities"]
    assert abs(roll["log_derivative"]["decay_rate"]) < 1e-6
    assert 'id="assumptions"' in html and "<code>vehicle.frames.spring_height</code>" in html
