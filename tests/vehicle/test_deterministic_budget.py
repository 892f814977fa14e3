"""No wall clock in a verdict: the nonlinear simulators stop on a count of right-hand-side evaluations, so a run gives the
same verdict and the same numbers on an idle machine and under load."""

from __future__ import annotations

import inspect
import subprocess
import sys

import numpy as np
import pytest

from maglev_opt.analysis.responses import worksheet_scenarios
from maglev_opt.design.analytic import closed_form_design
from maglev_opt.model.loop_model import loop_model
from maglev_opt.vehicle import (
    channel_set,
    nonlinear_vehicle_scenarios,
    simulate_nonlinear_module,
    simulate_nonlinear_vehicle,
    vehicle_body,
)
from problems import worksheet


@pytest.fixture(scope="module")
def car():
    problem = worksheet("controller.structure=modal")
    model = loop_model(problem)
    channels = channel_set(problem).channels
    spec = problem.spec
    gains = [closed_form_design(c.plant.mass, c.plant.stiffness, c.plant.current_gain, spec.damping, spec.bandwidth).gains.vector
             for c in channels]
    return problem, model, gains, vehicle_body(problem, model.plant), np.vstack([c.rows for c in channels])


def _runs(car):
    """A run that finishes (the passing step) and one that runs out of its evaluation budget (the descent, 300 calls)."""
    problem, model, gains, body, W = car
    scenarios = nonlinear_vehicle_scenarios(problem, body)
    out = []
    for name, calls in (("step_passing", 200_000), ("descent", 300)):
        r = simulate_nonlinear_vehicle(model.structure, gains, model.plant, list(model.loop_parameters), body, scenarios[name],
                                       problem.limits.coil_ampere_turns, channels=W, max_calls=calls)
        out.append({k: v for k, v in r.to_dict().items() if k != "wall_time_s"})
    module = simulate_nonlinear_module(model.structure, closed_form_design(model.plant.mass, model.plant.stiffness,
                                       model.plant.current_gain, problem.spec.damping, problem.spec.bandwidth).gains.vector,
                                       model.plant, list(model.loop_parameters), worksheet_scenarios(problem)["descent"],
                                       problem.limits.coil_ampere_turns, max_calls=400)
    out.append({"failure": module.failure, "passed": module.passed, "end_time": module.end_time})
    return out


def test_no_simulator_takes_a_wall_clock():
    for f in (simulate_nonlinear_vehicle, simulate_nonlinear_module):
        assert "wall_clock" not in inspect.signature(f).parameters, f.__name__


def test_the_same_verdict_and_numbers_under_cpu_load(car):
    idle = _runs(car)
    assert idle[0]["passed"] and not idle[1]["passed"] and not idle[2]["passed"]
    assert "300 right-hand-side evaluations" in idle[1]["failure"] and "400 right-hand-side evaluations" in idle[2]["failure"]
    # Two busy processes on this machine's cores (it has 2 here): the runs below get a fraction of the CPU.
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        loaded = _runs(car)
    finally:
        for p in busy:
            p.kill()
            p.wait()
    assert loaded == idle
