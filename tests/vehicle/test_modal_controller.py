"""The modal controller (controller.structure = "modal"): channels, exact decomposition, no marginal modes, the vehicle verdict."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from maglev_opt.design.analytic import closed_form_design
from maglev_opt.jobs.vehicle import vehicle_study
from maglev_opt.model.loop_model import loop_model
from maglev_opt.problem import load_problem
from maglev_opt.vehicle import DOF_NAMES, channel_set, coupled_vehicle, decompose_modes, vehicle_body

ROOT = Path(__file__).resolve().parents[2]
WORKSHEET = ROOT / "problems" / "worksheet.toml"


@pytest.fixture(scope="module")
def problem():
    return load_problem(WORKSHEET, ["controller.structure=modal"])


@pytest.fixture(scope="module")
def channels(problem):
    return channel_set(problem).channels


def _closed_forms(problem, channels):
    spec = problem.spec
    return [closed_form_design(c.plant.mass, c.plant.stiffness, c.plant.current_gain, spec.damping, spec.bandwidth).gains.vector
            for c in channels]


def test_channels_are_an_orthonormal_basis_of_the_actuated_combinations(problem, channels):
    model = loop_model(problem)
    J = vehicle_body(problem, model.plant).geometry.axis_rows
    W = np.vstack([c.rows for c in channels])
    assert [c.name for c in channels] == ["heave", "sway", "pitch", "yaw"]
    np.testing.assert_allclose(W @ W.T, np.eye(4), atol=1e-14)
    # The channels span range(J): projecting J onto them changes nothing, and every force-free combination is orthogonal.
    np.testing.assert_allclose(W.T @ (W @ J), J, atol=1e-12 * np.abs(J).max())
    force_free = decompose_modes(vehicle_body(problem, model.plant), model.plant.mass, model.plant.stiffness).force_free
    assert force_free.shape[1] == 8
    assert np.abs(W @ force_free).max() < 1e-13


def test_each_channel_plant_is_its_modes_mass_factor(problem, channels):
    plant = loop_model(problem).plant
    for c in channels:
        g = c.mode.load_scale if c.mode.load_scale > 0 else 1.0
        assert c.plant.mass * g == pytest.approx(plant.mass * c.mode.mass_factor, rel=1e-15)
        assert c.plant.stiffness * g == pytest.approx(plant.stiffness * (1 - c.mode.passive_stiffness), rel=1e-15)


def test_modal_loop_is_the_union_of_its_block_loops_and_has_no_marginal_mode(problem, channels):
    """Per-channel gains: the full coupled loop's eigenvalues equal the blocks' (each with its channel's gains) to 1e-9."""
    model = loop_model(problem)
    body = vehicle_body(problem, model.plant)
    gains = _closed_forms(problem, channels)
    W = np.vstack([c.rows for c in channels])
    full = coupled_vehicle(model.structure, gains, list(model.loop_parameters), body.magnets, body.mass_matrix, body.geometry.axis_rows,
                           body.passive_stiffness, body.passive_damping, body.load_rows, DOF_NAMES, ("Fz", "Fy"), channels=W, passive_rail=body.passive_rail,
                           channel_names=tuple(c.name for c in channels))
    dec = decompose_modes(body, model.plant.mass, model.plant.stiffness)
    by_name = dict(zip((c.name for c in channels), gains))
    parts = [dec.block_loop(model.structure, [by_name[b.motions[0]]], list(model.loop_parameters), b).poles for b in dec.blocks]
    union = np.concatenate(parts)
    full_eig = np.linalg.eigvals(full.A)
    assert len(union) == len(full_eig) == 2 * len(DOF_NAMES) + 4 * (model.structure.n_states - 2)
    scale = np.abs(full_eig).max()
    for z in union:  # every block eigenvalue is a full-loop eigenvalue, and the counts match
        assert np.abs(full_eig - z).min() <= 1e-9 * scale
    # The decentralized loop with the heave channel's gains on every module keeps 8 integrators at 0; the modal one none.
    decentral = coupled_vehicle(model.structure, gains[0], list(model.loop_parameters), body.magnets, body.mass_matrix,
                                body.geometry.axis_rows, body.passive_stiffness, body.passive_damping, body.load_rows, DOF_NAMES, ("Fz", "Fy"), passive_rail=body.passive_rail)
    assert int(np.sum(np.abs(np.linalg.eigvals(decentral.A)) < 1e-9 * scale)) == 8
    assert np.abs(full_eig).min() > 1e-3


def test_vehicle_study_of_the_modal_closed_form(problem, channels):
    """The closed form per channel: stable and certified as a full loop, but the passing step overdraws a coil."""
    study = vehicle_study(problem, channel_set(problem).with_gains(_closed_forms(problem, channels), "analytic_modal"), monte_carlo=False)
    out = study.to_dict()
    assert out["structure"] == "modal" and set(out["gains"]) == {"heave", "sway", "pitch", "yaw"}
    assert study.stability["stable"] and study.stability["marginal_modes"]["count"] == 0
    assert study.certificate["certified"] and study.certificate["states"] == len(study.vehicle.state_names) == 30
    assert study.certificate["decay_rate"] <= -study.stability["spectral_abscissa"]
    coil = [c for c in study.limits if c.name.startswith("vehicle peak coil current, step_passing")]
    assert len(coil) == 1 and not coil[0].satisfied and coil[0].value > coil[0].bound
    assert any("step_passing" in f for f in study.failures)


def test_worksheet_mode_keeps_the_worksheets_loops_and_says_so():
    """Worksheet mode reproduces eq. 29-32 (no coupled body): a modal structure is ignored, with a note, never an error."""
    run = subprocess.run([sys.executable, "-m", "maglev_opt", "analytic", str(WORKSHEET), "--set", "model.mode=worksheet",
                          "--set", "controller.structure=modal", "--json"], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 0, run.stderr
    assert any("controller.structure" in note and "ignored" in note for note in json.loads(run.stdout)["notes"])
    from maglev_opt.schema.controller import controller_structure

    assert controller_structure(load_problem(WORKSHEET, ["model.mode=worksheet"])) == "decentralized"
    assert controller_structure(load_problem(WORKSHEET)) == "modal"


@pytest.mark.slow
def test_modal_tuning_is_verified_and_passes_on_the_vehicle(problem, channels):
    """Every channel optimal, every limit strictly within its bound, and the full coupled loop passes every vehicle limit."""
    from maglev_opt.jobs.tune import tune_controller

    result = tune_controller(problem)
    assert result.ok and result.status == "optimal"
    for c in result.constraints:
        assert (c.value <= c.bound) if c.sense == "upper" else (c.value >= c.bound), c.name
    assert not any("gain_range" in c.name and c.active for c in result.constraints)
    study = vehicle_study(problem, result.design, monte_carlo=False)
    assert study.failures == []
    assert study.certificate["certified"]
    assert {c.name.split(", ")[1] for c in study.limits} >= {"gust", "descent", "step_passing"}
