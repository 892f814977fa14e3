"""Figures that compare designs on one loop: responses in every scenario, Bode and Nyquist with margins and Ms."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..analysis.evaluate import evaluate_design
from ..analysis.responses import worksheet_scenarios
from ..analysis.robustness import loop_response, robustness, sensitivity
from . import figures

#: Frequencies of the Bode and Nyquist plots [rad/s]: well below the integrator corner to past the sensors.
PLOT_OMEGA = np.logspace(-1, 5, 700)


def robustness_curves(model, designs: dict) -> tuple[list[dict], dict]:
    """(curves for figures.bode/nyquist, robustness dict per design); unstable designs get no curve."""
    curves, out = [], {}
    for label, gains in designs.items():
        if model.closed_loop(gains).spectral_abscissa >= 0:
            out[label] = {"status": "unstable"}  # margins of an unstable loop mean nothing
            continue
        loop = model.loop_gain(gains)
        r = robustness(loop).to_dict()
        r["status"] = "evaluated"
        out[label] = r
        curves.append({"label": label, "omega": PLOT_OMEGA, "L": loop_response(loop, PLOT_OMEGA),
                       "S": loop_response(sensitivity(loop), PLOT_OMEGA), "robustness": r})
    return curves, out


def comparison_figures(out_dir, problem, model, designs: dict) -> list[str]:
    """Write design_comparison, bode and nyquist (PNG and SVG) into ``out_dir``; returns the file names."""
    out_dir = Path(out_dir)
    d = problem.display
    responses = {}
    for label, gains in designs.items():
        ev = evaluate_design(model, worksheet_scenarios(problem), gains, problem.scenarios.descent.duration)
        if ev.stable:
            responses[label] = ev.responses
    names = []
    names += figures.save(figures.design_comparison(responses, d.length, d.ampere_turns, problem.limits.coil_ampere_turns,
                                                    f"{' against '.join(responses)}: {problem.name}"), out_dir, "design_comparison")
    curves, _ = robustness_curves(model, designs)
    if curves:
        where = f"{problem.name}, nominal plant, loop broken at the magnet's ampere-turns"
        names += figures.save(figures.bode(curves, f"Bode: {where}"), out_dir, "bode")
        names += figures.save(figures.nyquist(curves, f"Nyquist: {problem.name}, nominal plant"), out_dir, "nyquist")
    return names
