"""The figures of ``maglev-opt run``, drawn from its typed result after each stage, and the run with its report.

:class:`~maglev_opt.jobs.run.RunStudy` computes; it never draws. It takes :func:`stage_drawings` of each
stage as the stage ends (the caller passes it in, so the jobs layer does not depend on the report) and draws them
beside the next stages (:mod:`maglev_opt.jobs.figure_jobs`); the report is written when every drawing is in.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from ..jobs.run import RunSettings, RunStudy, SweepOptions
from ..jobs.run_result import FigureRecord, RunResult
from ..model.plant import open_loop
from ..problem import Problem
from . import figures
from .html import write_report

__all__ = ["analytic_figures", "run_study", "stage_drawings", "stage_figures"]


def records(names: list[str], stage: str, captions: dict[str, str], sub: str = "") -> list[FigureRecord]:
    """One record per figure stem in ``names`` (file names in ``figures/`` or ``figures/<sub>/``), with its caption."""
    prefix = f"figures/{sub}/" if sub else "figures/"
    out = []
    for stem in dict.fromkeys(Path(n).stem for n in names):
        files = {Path(n).suffix[1:]: prefix + n for n in names if Path(n).stem == stem}
        caption = captions.get(stem, stem.replace("_", " "))
        out.append(FigureRecord(f"{sub}/{stem}" if sub else stem, stage, caption, files))
    return out


def analytic_figures(study, out_dir: Path) -> list[str]:
    """The closed form's pole-zero map (worksheet Fig. 3) and its responses (Fig. 6A/6B); returns the file names."""
    ol = open_loop(study.model.plant).poles
    g = study.design.gains
    # Controller zeros: the double zero -wz of (1 + s/wz)^2 and the integral zero -Ki.
    zeros = [-study.design.omega_z, -study.design.omega_z, -g.Ki]
    title = f"{study.problem.name} ({study.problem.mode} mode)"
    # The dominant poles: the closed form places them at the spec's bandwidth; a decade beyond it lie the coil's,
    # the sensor's and the delay's (listed in the figure, not drawn).
    names = figures.save(figures.pole_zero_map(ol, study.evaluation.system.poles, np.array(zeros, dtype=complex),
                                               f"Pole-zero map: {title}", scale=study.design.bandwidth,
                                               scale_name="the spec's bandwidth"), out_dir, "pole_zero_map")
    d = study.problem.display
    names += figures.save(figures.scenario_responses(study.evaluation.responses, d.length, f"Closed-form design: {title}",
                                                     force_unit=d.force), out_dir, "responses")
    return names


def _analytic(result: RunResult, out: Path) -> list[FigureRecord]:
    p = result.problem
    title = f"{p.name} ({p.mode} mode)"
    return records(analytic_figures(result.analytic, out), "analytic", {
        "pole_zero_map": f"Pole-zero map (worksheet Fig. 3): open-loop poles, controller zeros and closed-loop poles of the "
                         f"closed-form design within ten times the spec's bandwidth, {title}; the far poles (coil, sensor, delay) "
                         "are listed under the axes",
        "responses": "Worksheet Figures 6A/6B: the gust and the descending guideway (inputs, from rest before t = 0) and the gap "
                     "error of the closed-form design (exact matrix exponentials), in the problem's display units"})


def _tune(result: RunResult, out: Path) -> list[FigureRecord]:
    tune = result.tune
    ev = tune.lead_evaluation if tune is not None else None
    if ev is None:
        return []
    p, d = result.problem, result.problem.display
    responses = {}
    if result.analytic is not None:
        responses["analytic"] = result.analytic.evaluation.responses
    if ev.stable:
        responses["tuned"] = ev.responses
    status = tune.result.status.value
    coil = "the magnet's current swing" if p.section("magnet").normal_conducting else "control-coil ampere-turns"
    if tune.modal:
        title = f"Tuned modal design ({status}), {tune.lead_channel} channel, against the closed form: {p.name}"
        caption = (f"Gap error and {coil} of the modal design's {tune.lead_channel} channel (the loop the gust and "
                   "the uniform guideway reach) and of the closed-form design in every scenario (nominal plant, exact responses)")
    else:
        title = (f"Tuned ({status}) against closed-form design: {p.name}" if ev.stable else
                 f"Closed-form design only: the tuned design ({status}) is unstable, its responses diverge")
        caption = (f"Gap error and {coil} of the tuned and the closed-form design in every scenario "
                   "(nominal plant, exact responses; dashed red: the coil limit where a response comes near it)")
    from ..analysis.limits import magnet_limits

    current_limit = next(bound for kind, bound, _ in magnet_limits(p) if kind in ("coil_current", "current_swing"))
    names = figures.save(figures.design_comparison(responses, d.length, d.ampere_turns, current_limit or p.limits.coil_ampere_turns, title),
                         out, "design_comparison")
    return records(names, "tune", {"design_comparison": caption})


def _robustness(result: RunResult, out: Path) -> list[FigureRecord]:
    curves = [m.curve for r in (result.robustness or {}).values() for m in r.loops.values() if m.curve is not None]
    if not curves:
        return []
    name = result.problem.name
    where = f"{name}, nominal plant, loop broken at the magnet's ampere-turns"
    names = figures.save(figures.bode(curves, f"Bode: {where}"), out, "bode")
    names += figures.save(figures.nyquist(curves, f"Nyquist: {name}, nominal plant"), out, "nyquist")
    return records(names, "robustness", {
        "bode": "Bode plot of the loop gain L and the sensitivity S = 1/(1+L); dotted: gain crossover (phase margin, the bar from "
                "-180 deg), dashed: Ms = max |S|; the unwrapped phase is drawn from a decade below to three times above the crossover",
        "nyquist": "Nyquist plot near -1: the curve stays outside the circle |1 + L| = 1/Ms; the tick on the negative real axis is "
                   "-1/(upper gain margin)"})


def _vehicle(result: RunResult, out: Path) -> list[FigureRecord]:
    return [r for design in (result.vehicle or {}) for r in _vehicle_design(result, out, design)]


def _vehicle_design(result: RunResult, out: Path, design: str) -> list[FigureRecord]:
    from .vehicle_figures import write_all

    study = result.vehicle[design]
    sub = "" if design == "analytic" else design
    names = write_all(study, out / sub if sub else out)
    captions = {Path(n).stem: f"Vehicle ({study.form}), {design} gains: {Path(n).stem.replace('_', ' ')}" for n in names}
    return records(names, "vehicle", captions, sub)


def _sweep(result: RunResult, out: Path) -> list[FigureRecord]:
    from ..sweep import sweep_grid
    from .sweep_figures import HEATMAPS, heatmaps

    names = heatmaps(result.sweep.database, sweep_grid(result.problem), result.problem, out)
    titles = {column: title for column, title, _ in HEATMAPS}
    captions = {Path(n).stem: f"Sweep heatmap: {titles.get(Path(n).stem.removeprefix('heatmap_'), Path(n).stem)}" for n in names}
    return records(names, "sweep", captions)


def _export(result: RunResult, out: Path) -> list[FigureRecord]:
    from .export_figures import export_figures

    names = export_figures(out, result.problem, result.export)
    nc = result.problem.section("magnet").normal_conducting
    coil, saturating = ("current swing", "the step scaled toward the chopper's range") if nc else ("coil", "the coil saturating")
    return records(names, "export", {
        "sample_rate_sweep": f"Discrete margins and the step's unsaturated {coil} peak against the sample rate (nominal plant), "
                             "with the limits and the lowest rate meeting them",
        "anti_windup_step": f"The step irregularity with {saturating}: back-calculation anti-windup, plain integration "
                            "and the unsaturated law" + (" (no further than an unsaturated gap error of half the nominal gap: "
                                                        "anti_windup.scenario says how far, and the runs whether the range was "
                                                        "reached)" if nc else ""),
        "z_plane": "Eigenvalues of the discrete closed loop (nominal plant) and the unit circle"})


_DRAW = {"analytic": _analytic, "tune": _tune, "robustness": _robustness, "vehicle": _vehicle, "sweep": _sweep, "export": _export}


def stage_drawings(stage: str, result: RunResult, figures_dir: Path) -> list:
    """The drawings of what ``stage`` produced, each a call that draws into ``figures_dir`` and returns its records:
    one per design on the vehicle stage (they can be drawn side by side), one for every other stage; none when the
    stage left no result to draw."""
    draw = _DRAW.get(stage)
    if draw is None or getattr(result, stage, None) is None:
        return []
    if stage == "vehicle":
        return [functools.partial(_vehicle_design, result, Path(figures_dir), design) for design in result.vehicle]
    return [functools.partial(draw, result, Path(figures_dir))]


def stage_figures(stage: str, result: RunResult, figures_dir: Path) -> list[FigureRecord]:
    """Draw what ``stage`` produced into ``figures_dir``, in this process (nothing when the stage left no result to draw)."""
    return [r for drawing in stage_drawings(stage, result, figures_dir) for r in drawing()]


def run_study(problem: Problem, out_dir: Path, *, sweep: SweepOptions | None = None, progress=None,
              settings: RunSettings | None = None) -> RunResult:
    """Run every stage for ``problem`` into ``out_dir``: summary.json, figures/ and report.html.

    Parameters
    ----------
    problem
        The validated problem (``problem.toml`` in ``out_dir`` is its exact text, overrides applied).
    out_dir
        Result directory, created if needed.
    sweep
        Executor options for the sweep stage (used only when the problem has a ``[sweep]`` table).
    progress
        Stage lines on stderr (default); pass ``Progress(name, stream)`` to redirect them.
    settings
        Which stages run and the vehicle stage's options (:class:`~maglev_opt.jobs.run.RunSettings`); default all.

    Returns
    -------
    RunResult
        Every stage's typed result; ``exit_code`` 0 when every design is verified and certified, 1 for a
        design failure (and 2 when a stage rejected its input). ``to_dict()`` is summary.json.
    """
    return run_driver(problem, out_dir, sweep=sweep, progress=progress, settings=settings).run()


def run_driver(problem: Problem, out_dir: Path, *, sweep: SweepOptions | None = None, progress=None,
               settings: RunSettings | None = None) -> RunStudy:
    """The run's driver with the report's figures and page attached (call ``.run()``)."""
    return RunStudy(problem, out_dir, sweep=sweep, progress=progress, figures=stage_drawings, report=write_report, settings=settings)
