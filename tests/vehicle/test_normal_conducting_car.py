"""The normal-conducting car (issue #32): the one car function with each magnet's circuit, held to the linear car
(its Jacobian at the equilibrium, state for state), to the module loop (the marginal modes' direction), and to the
decentralized controller's drift, which leaves the magnets' currents unread on the quotient."""

from __future__ import annotations

import numpy as np
import pytest

from maglev_opt.design.analytic import closed_form_of
from maglev_opt.model.loop_model import loop_model
from maglev_opt.problem import load_problem
from maglev_opt.vehicle import NonlinearVehicleModel, channel_set, coupled_vehicle, vehicle_body
from problems import ROOT

URBAN = ROOT / "problems" / "urban.toml"


@pytest.fixture(scope="module")
def urban():
    problem = load_problem(URBAN)
    model = loop_model(problem)
    return problem, model, vehicle_body(problem, model.plant)


def _controller(problem, model, structure):
    controller = channel_set(problem, structure=structure)
    spec = problem.spec
    return controller.with_gains([closed_form_of(model, spec.damping, spec.bandwidth, c.plant).gains.vector
                                  for c in controller.channels], "analytic")


def _linear(model, body, controller):
    return coupled_vehicle(model.structure, controller.loop_gains, list(model.loop_parameters), body.magnets, body.mass_matrix,
                           body.geometry.axis_rows, body.passive_stiffness, body.passive_damping, body.load_rows, body.dof_names,
                           ("Fz", "Fy"), channels=controller.measurement, channel_names=controller.loop_names,
                           passive_rail=body.passive_rail)


@pytest.mark.parametrize("structure", ["modal", "decentralized"])
def test_the_nonlinear_cars_jacobian_at_rest_is_the_linear_car(urban, structure):
    """Coils (the flux linkage, I = lambda / L(z), the clipped command and voltage) linearized by CasADi at the
    equilibrium: the linear car's LinearCoils (the flux state, its back-EMF), A and B to 1e-9, state by state; the
    right-hand side vanishes at rest (the preload and the voltage R I0 hold it)."""
    problem, model, body = urban
    controller = _controller(problem, model, structure)
    lin = _linear(model, body, controller)
    nl = NonlinearVehicleModel(model.structure, controller.loop_gains, model.plant, list(model.loop_parameters), body,
                               0.0, controller.measurement, model.coil)
    # The same states in the same places (the nonlinear car numbers its channels, the linear one names them).
    assert [n.split("_")[0] for n in nl.state_names] == [n.split("_")[0] for n in lin.state_names]
    assert sum(name.startswith("flux") for name in lin.state_names) == body.n_magnets
    X, u = np.zeros(nl.n_states), np.zeros(2 + body.n_magnets)
    assert np.abs(nl.rhs(X, u)).max() <= 1e-9
    A, B = nl.jacobians(X, u)
    # The flux state phi (ampere-turns) against lambda's deviation (V s): phi = N d(lambda) / L0 per magnet.
    scale = np.ones(nl.n_states)
    scale[[k for k, n in enumerate(nl.state_names) if n.startswith("flux")]] = model.coil.turns / model.coil.inductance
    A_phi = A * scale[:, None] / scale[None, :]
    B_phi = B * scale[:, None]
    assert np.abs(A_phi - lin.A).max() <= 1e-9 * np.abs(lin.A).max()
    assert np.abs(B_phi - lin.B).max() <= 1e-9 * np.abs(lin.B).max()


def test_the_decentralized_cars_marginal_modes_carry_the_flux_and_leave_the_currents_unread(urban):
    """With every module's own integrator, the force-free integrator combinations are eigenvectors at 0 only with the
    flux each commands (phi = Kf x3): A times the split's internal basis vanishes to rounding. The voltage and the
    current rate are blind to them; the current and the flux density are not, so the vehicle stage cannot read those
    limits on its quotient and says so."""
    from maglev_opt.jobs.vehicle import _split, vehicle_study

    problem, model, body = urban
    controller = _controller(problem, model, "decentralized")
    lin = _linear(model, body, controller)
    split = _split(model, controller.gains, body)
    N = split.internal
    # Each module's four magnets actuate its heave, roll and pitch: one twist a module pushes nothing.
    assert N.shape[1] == body.n_magnets - np.linalg.matrix_rank(body.geometry.axis_rows) == 5
    assert np.abs(lin.A @ N).max() <= 1e-9 * np.abs(lin.A).max()
    seen = {o.split("_")[0] for o, row in zip(lin.output_names, lin.C) if np.abs(row @ N).max() > 1e-9 * max(np.abs(row).max(), 1e-300)}
    assert {"coil", "flux"} <= seen and not {"voltage", "current"} & seen
    # The stage on a car it can simulate: with the problem's delay and sensors the decentralized closed form is unstable
    # (the modules' roll at 529 Hz), on the ideal loop it is stable (and the module states then are (x3, flux) alone).
    ideal = load_problem(URBAN, ['loop.delay="0 s"', 'loop.sensor_bandwidth="0 Hz"'])
    study = vehicle_study(ideal, _controller(ideal, loop_model(ideal), "decentralized"), monte_carlo=False, nonlinear_scenarios=())
    assert study.stability["stable"]
    assert study.unread_limits and all(set(k) == {"current_swing", "flux_density"} for k in study.unread_limits.values())
    assert any("not read" in f for f in study.failures)
