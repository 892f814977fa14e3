"""What sets the car's certified decay rate (roll, which the controller does not act on), its sensitivity to the assumed
vehicle.roll_damping, and the report's statement of both assumptions."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from maglev_opt.design.analytic import closed_form_design
from maglev_opt.jobs.vehicle import ROLL_DAMPING_RANGE, vehicle_study
from maglev_opt.model.loop_model import loop_model
from maglev_opt.report.html import render
from maglev_opt.vehicle import channel_set, decompose_modes, vehicle_body
from problems import ROOT, worksheet


@pytest.fixture(scope="module")
def modal():
    problem = worksheet("controller.structure=modal")
    channels = channel_set(problem).channels
    spec = problem.spec
    gains = [closed_form_design(c.plant.mass, c.plant.stiffness, c.plant.current_gain, spec.damping, spec.bandwidth).gains.vector
             for c in channels]
    study = vehicle_study(problem, channel_set(problem).with_gains(gains, "analytic_modal"), monte_carlo=False)
    return problem, channels, gains, study


def test_the_slowest_pair_is_roll_which_the_controller_does_not_act_on(modal):
    problem, channels, gains, study = modal
    origin = study.certificate["decay_rate_origin"]
    assert origin["dominant_mode"] == "roll" and origin["dominant_share"] > 0.99
    assert origin["controller_acts_on_it"] is False
    # Roll moves no magnet along its axis (the axes meet at the centre of mass): no channel sees it.
    J = vehicle_body(problem, loop_model(problem).plant).geometry.axis_rows
    assert np.abs(np.vstack([c.rows for c in channels]) @ J[:, 2]).max() < 1e-12 * np.abs(J).max()
    assert origin["eigenvalue"]["re"] == pytest.approx(study.certificate["spectral_abscissa"], rel=1e-12)


def test_the_decay_rate_follows_the_roll_damping_as_the_sway_roll_block_has_it(modal):
    """Each point of the sensitivity against the exact sway-and-roll block loop rebuilt at that damping (independent build)."""
    problem, channels, gains, study = modal
    points = study.certificate["decay_rate_origin"]["roll_damping_sensitivity"]["points"]
    assert [p["roll_damping"] for p in points] == sorted(set(ROLL_DAMPING_RANGE) | {problem.section("vehicle").roll_damping})
    model = loop_model(problem)
    sway = next(i for i, c in enumerate(channels) if c.name == "sway")
    for p in points:
        body = vehicle_body(problem, model.plant, roll_damping=p["roll_damping"])
        dec = decompose_modes(body, model.plant.mass, model.plant.stiffness)
        block = next(b for b in dec.blocks if b.name == "sway and roll")
        poles = dec.block_loop(model.structure, [gains[sway]], list(model.loop_parameters), block).poles
        assert p["decay_rate"] == pytest.approx(-poles.real.max(), rel=1e-9)
        assert p["slowest_mode"] == "roll"
    rates = [p["decay_rate"] for p in points]
    assert all(a < b for a, b in zip(rates, rates[1:]))  # more damping, faster decay
    assert rates[0] < 0  # without the eddy-current damping the car is unstable in roll


def test_the_report_names_the_mode_and_flags_both_assumptions(modal, tmp_path):
    problem, channels, gains, study = modal
    summary = json.loads((ROOT / "results" / "worksheet" / "summary.json").read_text())
    summary = copy.deepcopy(summary)
    summary["vehicle_choice"]["design"] = "analytic_modal"
    summary["vehicle"]["analytic_modal"]["certificate"] = json.loads(json.dumps(study.certificate, default=float))
    html = render(summary, tmp_path)
    assert "what sets the certified decay rate" in html
    assert "of its kinetic energy in" in html and ">roll<" in html
    assert "vehicle.roll_damping</code> =" in html and "limits.superconductor_ramp_rate</code> =" in html
    assert html.count("unsourced assumption") == 2
    assert "unstable at vehicle.roll_damping = " in html and 'data-digits="4">0</span>; the roll and sway' in html
