"""The one analysis layer: exact responses and peaks, frequency response, margins and Ms, H-inf norms.

Every caller (the tuner's check, the robustness stage, the reports, the sweep, the vehicle) reads these
quantities from here, so one design gets one set of numbers. Balancing is :mod:`maglev_opt.linalg`.
"""

from ..linalg import balance
from .evaluate import DesignEvaluation, evaluate_design
from .hinf import HinfNormResult, hinf_norm, hinf_norm_result
from .responses import ExactPeaks, Response, Scenario, peaks, scenario_metrics, simulate, worksheet_scenarios
from .robustness import LoopMargins, Robustness, design_margins, frequency_response, loop_response, margins, sensitivity

__all__ = ["DesignEvaluation", "ExactPeaks", "HinfNormResult", "LoopMargins", "Response", "Robustness", "Scenario", "balance", "design_margins",
           "evaluate_design", "frequency_response", "hinf_norm", "hinf_norm_result", "loop_response", "margins", "peaks",
           "scenario_metrics", "sensitivity", "simulate", "worksheet_scenarios"]
