"""Figures that compare designs on one loop: responses in every scenario, Bode and Nyquist with margins and Ms."""

from __future__ import annotations

from pathlib import Path

from ..analysis.evaluate import evaluate_design
from ..analysis.responses import worksheet_scenarios
from ..analysis.robustness import design_margins
from . import figures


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
    curves = [m.curve for m in design_margins(model, designs).values() if m.curve is not None]
    if curves:
        where = f"{problem.name}, nominal plant, loop broken at the magnet's ampere-turns"
        names += figures.save(figures.bode(curves, f"Bode: {where}"), out_dir, "bode")
        names += figures.save(figures.nyquist(curves, f"Nyquist: {problem.name}, nominal plant"), out_dir, "nyquist")
    return names
