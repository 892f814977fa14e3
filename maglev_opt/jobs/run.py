"""The main job: analytic design -> tuning -> robustness -> certificates -> vehicle -> sweep -> export.

Every stage's outcome is data: a design that is not verified, not certified or unstable is recorded
with its numbers in the typed :class:`~maglev_opt.jobs.run_result.RunResult`, and the later stages go
on with what exists. summary.json (its rendering) is rewritten after every stage (and in a ``finally``),
so an interrupted or crashing run keeps everything computed before it.

The driver computes and never draws: the figures and report.html come from callables its caller
passes in (:func:`maglev_opt.report.run_figures.run_study` passes the report's), so that this layer
does not depend on the report.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from ..analysis.evaluate import evaluate_design
from ..analysis.responses import worksheet_scenarios
from ..errors import EXIT_INTERNAL, MaglevError, ProblemError, save_traceback
from ..interrupts import on_interrupt, stage
from ..problem import Problem
from ..results import finite
from ..vehicle import Controller, channel_set
from .analytic import analytic_study
from .designs import channel_loops, resolve_design
from .figure_jobs import FigureJobs
from .run_result import (
    DESIGNS,
    INTERRUPTED,
    NOT_RUN,
    STAGES,
    DesignRobustness,
    RunResult,
    RunVerdict,
    StageRecord,
    TuneStage,
    VehicleChoice,
    summary_units,
    worksheet_slips,
)
from .tune import violations

__all__ = ["DESIGNS", "NONLINEAR_SCENARIOS", "STAGES", "Progress", "RunSettings", "RunStudy", "StageRecord", "RunVerdict", "SweepOptions", "summary_units", "worksheet_slips"]

#: ``figures(stage, result, figures_dir) -> [drawing]``: what a stage produced, to draw; each drawing a call with no
#: arguments that draws and returns its [FigureRecord] (:class:`~maglev_opt.jobs.figure_jobs.FigureJobs` runs them).
StageFigures = Callable[[str, RunResult, Path], list]
#: ``report(result, out_dir) -> path``: writes the page of a complete run.
Report = Callable[[RunResult, Path], Path]


class Progress:
    """One line per stage on stderr; on a terminal the line also counts the elapsed seconds while the stage runs."""

    def __init__(self, name: str, stream=None):
        self.name = name
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.total = len(STAGES)  # the stages the run counts (RunStudy sets its own)
        self._stop: threading.Event | None = None

    def start(self, index: int, stage: str) -> None:
        self.t0 = time.perf_counter()
        self.label = f"maglev-opt run: {self.name}: [{index}/{self.total}] {stage}"
        print(self.label + " ...", end="" if self.tty else "\n", file=self.stream, flush=True)
        if self.tty:
            self._stop = threading.Event()
            threading.Thread(target=self._tick, args=(self._stop,), daemon=True).start()

    def _tick(self, stop: threading.Event) -> None:
        while not stop.wait(1.0):
            print(f"\r{self.label} ... {time.perf_counter() - self.t0:.0f} s", end="", file=self.stream, flush=True)

    def resumed(self, index: int, stage: str, status: str) -> None:
        print(f"maglev-opt run: {self.name}: [{index}/{self.total}] {stage}: {status} (kept from the stopped run)",
              file=self.stream, flush=True)

    def note(self, text: str) -> None:
        print(f"maglev-opt run: {self.name}: {text}", file=self.stream, flush=True)

    def done(self, status: str, message: str) -> float:
        seconds = time.perf_counter() - self.t0
        if self._stop is not None:
            self._stop.set()
            self._stop = None
        text = f"{status} in {seconds:.1f} s" + (f": {message}" if message else "")
        print((f"\r{self.label}: " if self.tty else f"{self.label}: ") + text, file=self.stream, flush=True)
        return seconds


@dataclasses.dataclass(frozen=True)
class SweepOptions:
    """How the sweep stage runs its points (see :func:`maglev_opt.sweep.run_sweep`)."""

    executor: str = "local"
    workers: int = 1
    scheduler: str | None = None
    resume: bool = False

    def __post_init__(self):
        from ..errors import UsageError
        from ..sweep import max_workers

        if self.workers < 1:
            raise UsageError(f"--workers must be at least 1, got {self.workers}; fix: give --workers 1 or more")
        if self.workers > max_workers() and self.executor == "local":
            raise UsageError(f"--workers {self.workers} is more than 4 per core ({max_workers()} here); fix: give at most {max_workers()}")
        if self.scheduler and self.executor != "dask":
            raise UsageError("--scheduler needs --executor dask; fix: add --executor dask, or drop --scheduler")


#: The finished stages' state, kept beside summary.json for ``run --resume``.
CHECKPOINT = ".run-state.pickle"


#: The module scenarios the vehicle stage runs on the nonlinear magnet by default (every one).
NONLINEAR_SCENARIOS = ("gust", "descent", "step", "combined")


@dataclasses.dataclass(frozen=True, kw_only=True)
class RunSettings:
    """What a run computes beyond the problem file: keyword-only options of :class:`RunStudy` (``mo.run(settings=...)``).

    Parameters
    ----------
    stages
        The stages to run, a subset of ``STAGES`` (run in ``STAGES`` order); the others are absent from the result.
    monte_carlo
        The vehicle stage cross-checks the module's ride quality by Monte Carlo.
    nonlinear_scenarios
        The module scenarios the vehicle stage runs on the nonlinear magnet; ``()`` also skips the nonlinear car.
    figures_in_background
        Draw each stage's figures in a forked process beside the next stages (``jobs.figure_jobs``), collected in
        stage order before the report; False draws them in this process as each stage ends (the same drawing).
    """

    stages: tuple[str, ...] | None = None  # None: every stage
    monte_carlo: bool = True
    nonlinear_scenarios: tuple[str, ...] = NONLINEAR_SCENARIOS
    figures_in_background: bool = True

    def __post_init__(self):
        stages = STAGES if self.stages is None else self.stages
        unknown = [s for s in stages if s not in STAGES]
        if unknown:
            raise ValueError(f"unknown stage(s) {', '.join(unknown)}; the stages are {', '.join(STAGES)}")
        object.__setattr__(self, "stages", tuple(s for s in STAGES if s in stages))
        object.__setattr__(self, "nonlinear_scenarios", tuple(self.nonlinear_scenarios))


class _ResultsPickler(pickle.Pickler):
    """Pickles what the stages computed, not the solvers that computed it: a tuner (its NLP) and any CasADi object
    become None. No later stage uses them, and with them the worksheet's modal tune alone pickles to 1 GB in 25 s."""

    def reducer_override(self, obj):
        from ..design.tuning import Tuner

        if isinstance(obj, Tuner) or type(obj).__module__.partition(".")[0] == "casadi":
            return type(None), ()
        return NotImplemented


class RunStudy:
    """The stages of one run and the :class:`RunResult` they fill (see :func:`maglev_opt.report.run_figures.run_study`).

    ``figures`` draws each stage's figures as soon as the stage ends and ``report`` writes the page of a complete
    run; without them the run writes summary.json and problem.toml only.
    """

    def __init__(self, problem: Problem, out_dir: Path, *, sweep: SweepOptions | None = None, progress: Progress | None = None,
                 figures: StageFigures | None = None, report: Report | None = None, settings: RunSettings | None = None):
        self.problem = problem
        self.settings = settings or RunSettings()
        self.out = Path(out_dir)
        self.figures_dir = self.out / "figures"
        self.sweep_options = sweep or SweepOptions()
        self.progress = progress or Progress(problem.name)
        self.progress.total = len(self.settings.stages)
        self._drawings = figures
        self.figures = None if figures is None else FigureJobs(background=self.settings.figures_in_background)
        self.report = report
        self.model = None  # the problem's LoopModel, set by the analytic stage
        self.designs: dict[str, Controller] = {}  # every design that exists, by name (DESIGNS)
        self.vehicle_only: dict[str, Controller] = {}  # designs shown on the vehicle only (the problem's own closed form)
        self.result = RunResult(problem)
        self._running: str | None = None  # the stage whose progress line is open

    # ------------------------------------------------------------------ driver
    def run(self) -> RunResult:
        """Run every stage (with ``sweep.resume``, those a stopped run left undone) and return the typed result.

        Raises
        ------
        ProblemError
            On resume, when the problem (file plus overrides) differs from the stopped run's.
        KeyboardInterrupt
            After recording the interrupted stage (and the later ones as not run) in summary.json.
        """
        t0 = time.perf_counter()
        self.out.mkdir(parents=True, exist_ok=True)
        done = self._restore() if self.sweep_options.resume else ()
        (self.out / "problem.toml").write_text(self.problem.to_toml())
        # The CLI's signal handler writes the record through this (maglev_opt.interrupts); a library caller's
        # Ctrl-C arrives as KeyboardInterrupt and is recorded by _stage the same way.
        with on_interrupt(self._interrupted):
            try:
                for index, name in enumerate(self.settings.stages, start=1):
                    if name in done:
                        self.progress.resumed(index, name, self.result.stages[name].status)
                        continue
                    self._stage(index, name, getattr(self, f"_{name}"))
                    self._checkpoint()
            except KeyboardInterrupt:
                if self.figures is not None:
                    self.figures.stop()
                if not any(st.status == INTERRUPTED for st in self.result.stages.values()):  # between two stages
                    self._interrupted("", signal.SIGINT)
                raise
            finally:
                self._collect_figures(block=True)
                self.result.seconds = time.perf_counter() - t0
                self.result.verdict = RunVerdict.of(self.result.stages)
                self.write_summary()
                if self.result.verdict.complete and self.report is not None:
                    self.report(self.result, self.out)
        return self.result

    def write_summary(self) -> Path:
        # Written to a temporary file and renamed, so a crash (or a signal) mid-write never leaves half a summary.
        path = self.out / "summary.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(finite(self.result.to_dict()), indent=2) + "\n")
        os.replace(tmp, path)
        return path

    def _interrupted(self, name: str, signum: int) -> None:
        """Record a stop by ``signum`` in stage ``name``: that stage interrupted, the later ones not run; summary.json."""
        stages = self.settings.stages
        if name not in stages:  # stopped between stages or before the first: the first stage not recorded
            name = next((s for s in stages if s not in self.result.stages), None)
        how = signal.Signals(signum).name
        # The running stage's progress line is ended (on a terminal it is still counting seconds).
        seconds = self.progress.done(INTERRUPTED, f"stopped by {how}") if self._running is not None else 0.0
        self._running = None
        for later in stages:
            if later == name:
                self.result.stages[later] = StageRecord(INTERRUPTED, f"stopped by {how}; nothing of this stage is kept",
                                                        128 + signum, seconds)
            elif later not in self.result.stages:
                self.result.stages[later] = StageRecord(NOT_RUN, f"the run was stopped by {how} before this stage", None)
        # Whatever the stopped stage had stored of its own is not a result (an interrupted solve is never one).
        if name is not None:
            setattr(self.result, name, None)
            self.result.partial.pop(name, None)
            if name == "vehicle":
                self.result.vehicle_choice = None
        self.result.verdict = RunVerdict.of(self.result.stages)
        self.write_summary()

    # ------------------------------------------------------------------ resume
    def _checkpoint_path(self) -> Path:
        return self.out / CHECKPOINT

    def _checkpoint(self) -> None:
        """The finished stages' typed state, for ``--resume``: pickled atomically beside summary.json."""
        # Figures still being drawn are not in the result yet: a resumed run draws those stages' figures again.
        pending = self.figures.pending if self.figures is not None else ()
        state = {"digest": self.problem.digest(), "stages": dict(self.result.stages), "result": self.result, "figures_pending": pending,
                 "designs": self.designs, "vehicle_only": self.vehicle_only, "model": self.model}
        path = self._checkpoint_path()
        tmp = path.with_name(path.name + ".tmp")
        try:
            with open(tmp, "wb") as fh:
                _ResultsPickler(fh, protocol=pickle.HIGHEST_PROTOCOL).dump(state)
        except (pickle.PicklingError, TypeError, AttributeError) as exc:
            # A stage result that cannot be pickled costs the resume, never the run: the stale checkpoint goes too.
            tmp.unlink(missing_ok=True)
            path.unlink(missing_ok=True)
            self.progress.note(f"no checkpoint for --resume ({type(exc).__name__}: {exc}); a stopped run would start again")
            return
        os.replace(tmp, path)

    def _restore(self) -> tuple[str, ...]:
        """The stages a stopped run finished, restored from its checkpoint; () without one."""
        path = self._checkpoint_path()
        try:
            with open(path, "rb") as fh:
                state = pickle.load(fh)
        except FileNotFoundError:
            return ()
        except Exception as exc:  # a checkpoint of another version of this package, or a torn file: start afresh
            self.progress.note(f"ignoring {path.name} ({type(exc).__name__}): every stage runs again")
            return ()
        digest = self.problem.digest()
        if state.get("digest") != digest:
            raise ProblemError(self.problem.source, "", f"the problem changed since the run in {self.out} began "
                               f"(digest {digest[:12]} != stored {str(state.get('digest', '?'))[:12]})",
                               "restore the problem and overrides, or run into a new --out without --resume")
        done = tuple(name for name, record in state["stages"].items() if record.status not in (INTERRUPTED, NOT_RUN))
        self.result = state["result"]
        self.result.problem = self.problem
        self.result.stages = {name: state["stages"][name] for name in done}
        self.result.verdict = RunVerdict("running", None, False)
        self.designs, self.vehicle_only = state["designs"], state["vehicle_only"]
        self.model = state["model"]
        if self.figures is not None:
            for name in state.get("figures_pending", ()):
                if name in done:
                    self.figures.submit(name, self._drawings(name, self.result, self.figures_dir))
        return done

    def _stage(self, index: int, name: str, body) -> None:
        self.progress.start(index, name)
        self._running = name
        trace = None
        try:
            with stage(name):
                status, message = body()
                code = 1 if status == "failed" else 0
                if self.figures is not None:  # drawn beside the next stages (FigureJobs), collected in stage order
                    self.figures.submit(name, self._drawings(name, self.result, self.figures_dir))
        except MaglevError as exc:  # a design failure or bad stage input: data, with the partial result if any
            status, message, code = "failed", str(exc), exc.exit_code
            if getattr(exc, "result", None) is not None:
                self.result.partial[name] = exc.result
        except KeyboardInterrupt:  # a library caller's Ctrl-C: recorded, then passed on
            self._interrupted(name, signal.SIGINT)
            raise
        except Exception as exc:  # a crash in one stage (or in drawing it) must not lose the others' results
            # A bug, never a design failure: exit 4, and the whole traceback (a pool worker's included) in a file.
            saved = save_traceback(exc, self.out, f"traceback-{name}.txt")
            status, message, code = "error", f"{type(exc).__name__}: {exc}" + (f" (traceback: {saved.name})" if saved else ""), EXIT_INTERNAL
            trace = tuple(traceback.format_exc(limit=6).splitlines()[-12:])
        self._running = None
        self.result.stages[name] = StageRecord(status, message, code, self.progress.done(status, message), trace)
        self._collect_figures(block=False)
        self.write_summary()

    def _collect_figures(self, block: bool) -> None:
        """The figures drawn so far into the result; a stage whose drawing raised becomes an error (exit 4), its
        traceback in a file, and keeps every number it computed."""
        if self.figures is None:
            return
        for name, outcome in self.figures.collect(block):
            if not isinstance(outcome, Exception):
                self.result.figures += outcome
                continue
            saved = save_traceback(outcome, self.out, f"traceback-{name}-figures.txt")
            if getattr(outcome, "trace", "") and saved is not None:
                saved.write_text(outcome.trace)
            record = self.result.stages.get(name)
            message = (f"drawing its figures failed: {outcome}" + (f" (traceback: {saved.name})" if saved else ""))
            self.result.stages[name] = StageRecord("error", message, EXIT_INTERNAL, record.seconds if record else None, None)

    # ------------------------------------------------------------------ loops
    def _loop_model(self):
        if self.model is None:  # the analytic stage failed before building it
            from ..model.loop_model import loop_model

            self.model = loop_model(self.problem)
        return self.model

    def _loops(self, design: Controller) -> list[tuple[str, object, list[float]]]:
        """(label, loop model, gains) of every channel's own loop (:func:`~maglev_opt.jobs.designs.channel_loops`)."""
        return channel_loops(design, self._loop_model())

    # ------------------------------------------------------------------ stages
    def _analytic(self) -> tuple[str, str]:
        study = analytic_study(self.problem)
        self.model = study.model
        self.result.analytic = study
        # The module loop's closed form (the worksheet's design) on every module: the decentralized controller.
        module = channel_set(self.problem, structure="decentralized").with_gains([study.design.gains.vector], "analytic")
        self.designs["analytic"] = module
        if not study.evaluation.stable:
            return "failed", f"the closed-form design is unstable on this loop (spectral abscissa {study.evaluation.system.spectral_abscissa:.4g} 1/s)"
        own = resolve_design(self.problem, "analytic")
        if own.names != module.names:
            # The worksheet's closed form at each channel's own plant: the problem's structure with the hand design,
            # shown on the vehicle beside the decentralized closed form (same design rule, the other structure).
            self.vehicle_only = {f"analytic_{own.structure}": dataclasses.replace(own, design=f"analytic_{own.structure}")}
        return "ok", ""

    def _omega_ol(self) -> float | None:
        return self.result.analytic.design.omega_ol if self.result.analytic is not None else None

    def _tune(self) -> tuple[str, str]:
        """One tuning per channel of the problem's controller; the lead channel's responses stand for the design."""
        if not self.problem.tune.closed_form and not (self.problem.has("tune") or self.problem.has("constraints")):
            # With no limits the "optimum" is wherever the gain bounds let the gust peak shrink most:
            # not a design anyone asked for, so not one to carry into the certificate and vehicle stages.
            return "skipped", "the problem has no [tune] or [constraints] table: nothing to tune against"
        from .tune import tune_controller

        result = tune_controller(self.problem)
        self.result.tune = TuneStage(result, self.problem.tune.closed_form, self._omega_ol())
        if result.design is None:
            missing = [ch.name for ch, r in zip(result.channels, result.results) if r.gains is None]
            return "failed", f"{result.status.value}: no gains" + (
                f" for the {', '.join(missing)} channel(s)" if len(result.channels) > 1 else
                f" ({result.results[0].solver.get('return_status', 'no solver status')})")
        self.designs["tuned"] = result.design
        scenarios = worksheet_scenarios(self.problem)
        nominal = {name: evaluate_design(model, scenarios, g, self.problem.scenarios.descent.duration)
                   for name, (_, model, g) in zip(result.design.names, self._loops(result.design))}
        self.result.tune = dataclasses.replace(self.result.tune, nominal=nominal)
        if not result.ok:
            violated = violations(result)
            return "failed", f"{result.status.value}" + (f": {violated}" if violated else "")
        if len(result.channels) == 1:
            return "ok", result.status.value
        names = ", ".join(result.design.names)
        return "ok", (f"{result.status.value}: {result.controller.structure} controller, channels {names}, "
                      f"each verified at its {len(result.results[0].models)} models")

    def _robustness(self) -> tuple[str, str]:
        if not self.designs:
            return "skipped", "no design to analyse"
        from ..analysis.robustness import design_margins

        out = {}
        for name, design in self.designs.items():
            loops = {}
            for label, model, g in self._loops(design):
                loops.update(design_margins(model, {label: g}))
            if len(design.channels) > 1:  # the design's entry is its lead channel's, with every channel beside it
                lead = design.names[design.lead]
                out[name] = DesignRobustness(loops, f"{name} ({lead})", lead)
            else:
                out[name] = DesignRobustness(loops, name)
        self.result.robustness = out
        unstable = [name for name, r in out.items() if r.unstable]
        if unstable:
            return "failed", "unstable closed loop: " + ", ".join(unstable)
        return "ok", ""

    def _certificate(self) -> tuple[str, str]:
        if not self.designs:
            return "skipped", "no design to certify"
        from .certify import certify_controller

        # A design is certified when every channel's loop is (the vehicle stage certifies the coupled loop itself).
        out = {name: certify_controller(self.problem, design, model=self._loop_model()) for name, design in self.designs.items()}
        self.result.certificate = out
        problems = [f"{name}: {c.status}" for name, c in out.items() if not c.certified]
        return ("failed", "; ".join(problems)) if problems else ("ok", "")

    def _vehicle(self) -> tuple[str, str]:
        """Every design on the vehicle; the stage's verdict is the chosen design's (the others are shown, not judged)."""
        if not self.designs:
            return "skipped", "no design to put on the vehicle"
        from .vehicle import vehicle_study

        chosen, why = self._chosen_design()
        out, problems, others = {}, [], []
        for name, design in {**self.designs, **self.vehicle_only}.items():
            study = vehicle_study(self.problem, design, monte_carlo=self.settings.monte_carlo,
                                  nonlinear_scenarios=self.settings.nonlinear_scenarios)
            out[name] = study
            (problems if name == chosen else others).extend(f"{name}: {f}" for f in study.failures)
        self.result.vehicle = out
        self.result.vehicle_choice = VehicleChoice(chosen, why, tuple(others))
        if self.problem.info.assumed:
            self.result.assumptions = self._sensitivities(chosen)
        if problems:
            return "failed", "; ".join(problems)
        return "ok", f"{chosen} design ({why})" + (f"; the design not chosen fails: {'; '.join(others)}" if others else "")

    def _sensitivities(self, chosen: str):
        """What rests on each assumed value, for the design the study stands behind (its binding limits, if tuned)."""
        from .assumptions import sensitivity_study

        design = {**self.designs, **self.vehicle_only}[chosen]
        active = ()
        if chosen == "tuned" and self.result.tune is not None:
            active = tuple(c.key for c in self.result.tune.result.constraints if c.active and c.key is not None)
        return sensitivity_study(self.problem, design, active)

    def _chosen_design(self) -> tuple[str, str]:
        """The design the study stands behind: the tuned one when its tuning is verified, else the closed form."""
        tune = self.result.stages.get("tune")
        if "tuned" in self.designs and tune is not None and tune.status == "ok":
            tuned = self.designs["tuned"]
            if len(tuned.channels) > 1:
                return "tuned", (f"controller.structure = \"{tuned.structure}\": every channel ({', '.join(tuned.names)}) tuned and "
                                 "verified at its own models, no force-free integrator left to drift")
            models = self.result.tune.result.models if self.result.tune is not None else []
            modes = sorted({m["mode"] for m in models if m.get("mode", "module loop") != "module loop"})
            return "tuned", ("tuning verified at every model" + (f", vehicle modes {', '.join(modes)} included" if modes else ""))
        reason = ("no tuned design" if "tuned" not in self.designs or tune is None else f"tuning {tune.status}: {tune.message}")
        # The closed form of the problem's own controller: analytic_modal for a modal problem (the decentralized closed
        # form beside it is the worksheet's structure, shown for comparison), else the decentralized one.
        own = next(iter(self.vehicle_only), "analytic")
        return own, ("the closed form" + ("" if own == "analytic" else f" of the problem's {own.split('_', 1)[1]} controller")
                     + f", because {reason}")

    def _sweep(self) -> tuple[str, str]:
        if self.problem.sweep is None:
            return "skipped", "the problem has no [sweep] table"
        from ..sweep import run_sweep, sweep_grid

        opts = self.sweep_options
        bar = None
        if self.progress.tty:
            from tqdm import tqdm

            tqdm.monitor_interval = 0  # no monitor thread: the local pool forks
            bar = tqdm(total=sweep_grid(self.problem).size, unit="pt", file=self.progress.stream, desc="sweep", leave=False)
        try:
            result = run_sweep(self.problem, self.out, executor=opts.executor, workers=opts.workers, scheduler=opts.scheduler,
                               resume=opts.resume, progress=bar.update if bar is not None else None,
                               # A run recomputes its whole output directory; --resume keeps the stored points instead.
                               restart=not opts.resume)
        finally:
            if bar is not None:
                bar.close()
        # A sweep point is the module loop at that mass and gap (its 9 models): with a modal controller, not its channels.
        own = channel_set(self.problem)
        scope = "" if all(c.per_module for c in own.channels) else f"; each point is the module loop (decentralized), not the {own.structure} channels"
        self.result.sweep = result
        self.result.sweep_scope = "the module loop at each grid point, over its uncertainty models" + scope
        out = result.to_dict()
        counts = ", ".join(f"{v} {k}" for k, v in out["status_counts"].items())
        if out["status"] != "complete":
            return "failed", f"incomplete: {counts}{scope}"
        return "ok", f"{out['points']} points ({counts}){scope}"

    def _export(self) -> tuple[str, str]:
        """The digital controller of the tuned design (else the closed form) and its C, with a [controller] table."""
        if not self.problem.gives("controller.sample_rate"):
            # [controller] may only choose the structure; a digital controller is asked for by its sample rate.
            return "skipped", ("the problem asks for no digital controller (no controller.sample_rate); "
                               "maglev-opt export builds one (default 4 kHz)" if self.problem.has("controller")
                               else "the problem has no [controller] table")
        if not self.designs:
            return "skipped", "no design to export"
        from .export import export_study

        # The tuned design, else the problem's own closed form (its structure: the closed form at each channel's plant).
        design = self.designs["tuned"] if "tuned" in self.designs else resolve_design(self.problem, "analytic")
        # retune always: the report shows the continuous, the discretized and the tuned-for-sampling designs side by side
        result = export_study(self.problem, design, self.out / "export", retune="always")
        self.result.export = result
        if result.status != "ok":
            failed = [r["name"] for r in result.limits if not r["satisfied"]]
            return "failed", f"{design.design} design at {result.sample_rate_hz:g} Hz: {result.status}" + (f" ({', '.join(failed)})" if failed else "")
        return "ok", f"{design.design} design at {result.sample_rate_hz:g} Hz"
