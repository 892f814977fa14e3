"""What sets the car's certified decay rate (roll, which the controller does not act on, held by the fringing field and
damped by its eddy currents), its sensitivity to the assumed vehicle.roll_damping, and the report's statement of both."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from maglev_opt.design.analytic import closed_form_design
from maglev_opt.jobs.assumptions import figures, moved
from maglev_opt.jobs.vehicle import vehicle_study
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


def test_what_holds_and_damps_the_roll_pair_is_read_from_its_eigenvector(modal):
    """On the worksheet's car the only passive elements are the magnets' fringing field and its eddy-current damping."""
    problem, channels, gains, study = modal
    origin = study.certificate["decay_rate_origin"]
    assert origin["held_by"]["the magnets' fringing field"] == pytest.approx(1.0, abs=1e-12)
    assert origin["damped_by"]["the magnets' eddy-current damping"] == pytest.approx(1.0, abs=1e-12)
    assert origin["held_by"]["the air springs"] == 0.0
    assert "held by the magnets' fringing field (100 %)" in origin["why"] and "roll (100 %)" in origin["why"]


@pytest.mark.parametrize("roll_damping", [0.0, 0.025, 0.1])
def test_the_sensitivity_study_decay_rate_is_the_sway_roll_block_loop_at_that_damping(modal, roll_damping):
    """The study's decay rate with vehicle.roll_damping moved, against the exact sway-and-roll block loop rebuilt at that
    damping (an independent build: the modal decomposition, not the coupled car the study closes)."""
    problem, channels, gains, study = modal
    model = loop_model(problem)
    at = figures(moved(problem, "vehicle.roll_damping", value=roll_damping), dict(zip([c.name for c in channels], gains)))
    body = vehicle_body(problem, model.plant, roll_damping=roll_damping)
    dec = decompose_modes(body, model.plant.mass, model.plant.stiffness)
    block = next(b for b in dec.blocks if b.name == "sway and roll")
    sway = next(i for i, c in enumerate(channels) if c.name == "sway")
    poles = dec.block_loop(model.structure, [gains[sway]], list(model.loop_parameters), block).poles
    assert at.decay_rate == pytest.approx(-poles.real.max(), rel=1e-9)
    if roll_damping == 0.0:
        assert at.decay_rate < 0  # without the eddy-current damping the car is unstable in roll


def test_the_report_names_the_mode_and_what_holds_it(modal, tmp_path):
    problem, channels, gains, study = modal
    summary = json.loads((ROOT / "results" / "worksheet" / "summary.json").read_text())
    summary = copy.deepcopy(summary)
    summary["vehicle_choice"]["design"] = "analytic_modal"
    summary["vehicle"]["analytic_modal"]["certificate"] = json.loads(json.dumps(study.certificate, default=float))
    html = render(summary, tmp_path)
    assert "what sets the certified decay rate" in html
    assert "of its kinetic energy in" in html and ">roll<" in html
    assert "held by the magnets&#x27; fringing field (100 %)" in html
    # Both assumptions are listed by the problem file, and so by the report's ranked table.
    assert "<code>vehicle.roll_damping</code> =" in html and "<code>limits.superconductor_ramp_rate</code> =" in html
