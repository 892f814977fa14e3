"""The analytic job: closed-form gains for a problem, evaluated exactly on the problem's loop."""

from __future__ import annotations

from dataclasses import dataclass

from ..analysis.evaluate import DesignEvaluation, characteristic_polynomial, evaluate_design
from ..analysis.responses import SCENARIO_UNITS, worksheet_scenarios
from ..design.analytic import AnalyticDesign, Gains, closed_form_of
from ..model.loop_model import LoopModel, loop_model
from ..problem import Problem
from ..results import RATE

GAIN_UNITS = Gains.UNITS
PLANT_UNITS = {"mass": "kg", "stiffness": "N/m", "current_gain": "N/A", "gap": "m", "ampere_turns": "A",
               "magnet_constant": "N*m^2/A^2", "force": "N"}


def units_map() -> dict:
    """Field name -> SI unit for every number in the analytic JSON."""
    return {
        "gains": GAIN_UNITS,
        "plant": PLANT_UNITS,
        "spec": {"damping": "1", "bandwidth": "rad/s"},
        "closed_loop_poles": "rad/s",
        "spectral_abscissa": RATE,
        "scenarios": SCENARIO_UNITS,
        "limits": {"coil_ampere_turns": "A"},
    }


@dataclass(frozen=True)
class AnalyticStudy:
    problem: Problem
    model: LoopModel
    design: AnalyticDesign
    evaluation: DesignEvaluation

    def to_dict(self) -> dict:
        ev = self.evaluation
        return {
            "status": "closed_form",
            "problem": self.problem.name,
            "source": self.problem.source,
            "mode": self.problem.mode,
            "units": units_map(),
            "plant": self.model.plant.to_dict(),
            "spec": {"damping": self.design.damping, "bandwidth": self.design.bandwidth},
            "loop": {"states": list(self.model.structure.state_names),
                     "coil_time_constant": self.model.loop_parameters[0],
                     "sensor_bandwidth": self.model.loop_parameters[1],
                     "delay": self.model.loop_parameters[2]},
            "gains": self.design.gains.to_dict(self.design.omega_ol),
            "closed_loop_poles": ev.poles_dict(),
            "spectral_abscissa": ev.system.spectral_abscissa,
            "characteristic_polynomial": [float(c) for c in characteristic_polynomial(ev.system)],
            "scenarios": ev.metrics,
            "limits": {"coil_ampere_turns": self.problem.limits.coil_ampere_turns},
            "corrections": list(self.model.corrections),
            "notes": list(self.model.notes),
        }


def analytic_study(problem: Problem) -> AnalyticStudy:
    """Closed-form design for the problem's spec, evaluated on its loop (with any loop dynamics)."""
    model = loop_model(problem)
    design = closed_form_of(model, problem.spec.damping, problem.spec.bandwidth)
    evaluation = evaluate_design(model, worksheet_scenarios(problem), design.gains.vector, problem.scenarios.descent.duration)
    return AnalyticStudy(problem, model, design, evaluation)
