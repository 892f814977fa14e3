"""The library: one function per job of the command line, on a :class:`~maglev_opt.problem.Problem`, options keyword-only.

``import maglev_opt as mo`` re-exports these names (lazily: importing the package costs nothing). Each function is
the job its sub-command runs, so a notebook and ``maglev-opt`` give the same numbers::

    p = mo.load_problem("problems/worksheet.toml", tune__starts=1)
    mo.closed_form(p)                 # maglev-opt analytic: the closed form, as a Controller
    result = mo.tune(p)               # maglev-opt tune: result.design, result.ok, result.status
    mo.certify_design(p, result.design).certified     # maglev-opt certify --design tuned
    mo.simulate(p, result.design, "gust").plot("gust.png")

A *design* argument is a :class:`~maglev_opt.vehicle.Controller` with gains (what :func:`closed_form`, :func:`tune`
and :func:`resolve_design` return), or a name as ``--design`` takes it: ``"analytic"``, ``"tuned"`` or a JSON file.
A design's channels are always the problem's own (:func:`~maglev_opt.vehicle.channel_set`): a Controller tuned on
another problem lends its gains, never its plants.
"""

from __future__ import annotations

import dataclasses
import io
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .problem import Problem, dotted_keys
from .problem import load_problem as _load_problem_file

if TYPE_CHECKING:  # the jobs are imported where they run: loading a problem imports no solver
    from .analysis.responses import Scenario
    from .jobs.run import RunSettings, SweepOptions
    from .jobs.run_result import DesignCertificate, RunResult
    from .jobs.tune import ControllerTuneResult
    from .jobs.vehicle import VehicleStudy
    from .vehicle import Controller

__all__ = ["SCENARIOS", "Response", "certify_design", "closed_form", "load_problem", "resolve_design",
           "run", "simulate", "tune", "vehicle_study"]

#: The scenarios of every problem (``[scenarios.*]``; ``combined`` is the three at once).
SCENARIOS = ("gust", "descent", "step", "combined")
#: SI unit of every signal of a :class:`Response`.
SIGNAL_UNITS = {"Fd": "N", "g": "m", "gap": "m", "gap_error": "m", "coil_ampere_turns": "A", "sc_ampere_turns": "A",
                "acceleration": "m/s^2", "sc_ramp_rate": "A/s"}


# --------------------------------------------------------------------------- problems


def load_problem(path: str | os.PathLike, overrides: Mapping[str, Any] | None = None, **keys: Any) -> Problem:
    """Read and validate a problem file, with some of its keys changed.

    Parameters
    ----------
    path : str or PathLike
        The TOML problem file (e.g. ``"problems/worksheet.toml"``).
    overrides : mapping of str to value, optional
        Dotted keys as in the file and ``maglev-opt keys`` (``{"controller.structure": "decentralized"}``) to
        their values.
    **keys
        The same with ``__`` for each dot: ``controller__structure="decentralized"``, ``spec__bandwidth="12 Hz"``,
        ``tune__starts=1``. A value is what the file would hold: a string with its unit for a quantity, a plain
        number for a dimensionless key or a count, ``True``/``False``, a string choice; ``None`` removes the key.

    Returns
    -------
    Problem
        Frozen and validated, every quantity in SI; the overrides are in its TOML (``to_toml()``) and digest.

    Raises
    ------
    ProblemError
        A missing or malformed file or a bad key or value: one line naming the file, the key and the fix, the
        same as ``maglev-opt ... --set KEY=VALUE`` gives.

    See Also
    --------
    Problem.with_ : the same overrides on a problem already loaded.
    """
    return _load_problem_file(path, values=dotted_keys(overrides, keys))


# --------------------------------------------------------------------------- designs


def closed_form(problem: Problem) -> Controller:
    """The worksheet's closed-form design for the problem's spec (damping, bandwidth) at each channel's own plant.

    ``maglev-opt analytic`` prints these gains for a decentralized controller (one ``module`` channel); a modal
    controller gets one closed form per rigid-body channel.

    Parameters
    ----------
    problem : Problem
        The validated problem.

    Returns
    -------
    Controller
        The problem's channels with one [Ka, Kv, Ki, Kf] each (SI: s^2, s, 1/s, A/m), ``design = "analytic"``.
    """
    from .jobs.designs import resolve_design as resolve

    return resolve(problem, "analytic")


def tune(problem: Problem) -> ControllerTuneResult:
    """Tune every channel of the problem's controller: exactly the NLPs ``maglev-opt tune`` solves.

    Options are the problem's ``[tune]``, ``[constraints]`` and ``[uncertainty]`` keys; change them with
    :meth:`Problem.with_` (``p.with_(tune__starts=1)`` for one start instead of the default's multistart).

    Parameters
    ----------
    problem : Problem
        The validated problem; its cost caps are checked before the first solve.

    Returns
    -------
    ControllerTuneResult
        ``.design`` the tuned Controller (None when a channel has no gains), ``.ok`` whether every channel's
        optimum was verified at every model, ``.status``, ``.constraints`` (every limit with its value, bound and
        unit), ``.results`` per channel and ``to_dict()`` (the JSON of ``maglev-opt tune --json``). A result that
        is not ``ok`` is never a design: check it before using ``.design``.

    Raises
    ------
    ProblemError
        When a simulation of the problem would exceed a cost cap.
    """
    from .jobs.costs import check_costs
    from .jobs.tune import tune_controller

    check_costs(problem)
    return tune_controller(problem)


def resolve_design(problem: Problem, design: Controller | str | os.PathLike) -> Controller:
    """A design as a Controller with gains, on the problem's own channels.

    Parameters
    ----------
    problem : Problem
        The validated problem; its controller (``controller.structure``) gives the channels.
    design : Controller, str or PathLike
        A Controller with gains (its gains are put on the problem's channels, which must have the same names);
        ``"analytic"`` (:func:`closed_form`); ``"tuned"`` (:func:`tune`, which must verify); or a JSON file of
        gains (what ``maglev-opt tune --json`` or ``analytic --json`` print), as ``--design`` takes it.

    Returns
    -------
    Controller
        One [Ka, Kv, Ki, Kf] per channel (SI).

    Raises
    ------
    DesignFailure
        ``"tuned"`` when the tuning is not verified (the failure's ``result`` holds its JSON).
    UsageError
        A design file that is missing, malformed or without gains for every channel.
    ValueError
        A Controller without gains, or whose channels are not the problem's.
    """
    from .jobs.designs import resolve_design as resolve
    from .vehicle import Controller, channel_set

    if isinstance(design, Controller):
        if design.gains is None:
            raise ValueError("the controller has no gains: pass mo.closed_form(p), mo.tune(p).design or a design name")
        own = channel_set(problem)
        if own.names != design.names:
            raise ValueError(f"the design's channels ({', '.join(design.names)}) are not the problem's "
                             f"({own.structure}: {', '.join(own.names)}); fix: tune or resolve the design on this problem, "
                             "or set controller.structure to match it")
        # The problem's plants, the design's gains: a design carried over from another problem (other mass, gap) must
        # be evaluated at this one's channels, not at the plants it was tuned on.
        return own.with_gains(design.gains, design.design)
    if isinstance(design, (str, os.PathLike)):
        return resolve(problem, os.fspath(design))
    raise TypeError(f"a design is a Controller or 'analytic', 'tuned' or a JSON file, not {type(design).__name__}")


def certify_design(problem: Problem, design: Controller | str | os.PathLike) -> DesignCertificate:
    """Certify a design: every channel's loop at its own plant, nominal decay rate, H-inf bounds and the robust box.

    What ``maglev-opt certify`` computes. (Not ``mo.certify``: ``maglev_opt.certify`` is the certificates' package,
    which the import system binds on the package as soon as a job imports it.)

    Parameters
    ----------
    problem : Problem
        The validated problem (its loop and ``[uncertainty]`` box).
    design : Controller, str or PathLike
        See :func:`resolve_design`.

    Returns
    -------
    DesignCertificate
        ``.certified`` when every channel's loop is (each part verified in exact rational arithmetic), ``.status``,
        ``.loops`` (label -> CertificateStudy with its decay rate, H-inf entries and robust study), ``to_dict()``.
        An unstable design is a result (``certified = False``), not an error.

    Raises
    ------
    ProblemError
        When a simulation of the problem would exceed a cost cap.
    """
    from .jobs.certify import certify_controller
    from .jobs.costs import check_costs

    check_costs(problem)
    return certify_controller(problem, resolve_design(problem, design))


def vehicle_study(problem: Problem, design: Controller | str | os.PathLike, *, monte_carlo: bool = True,
                  nonlinear_scenarios: tuple[str, ...] = SCENARIOS) -> VehicleStudy:
    """A design on the 12-module vehicle: stability, certificate, every module's limits, nonlinear runs, ride quality.

    What ``maglev-opt vehicle`` computes. (Not ``mo.vehicle``: ``maglev_opt.vehicle`` is the vehicle models' package.)

    Parameters
    ----------
    problem : Problem
        The validated problem; its ``[vehicle]`` and ``[ride]`` sections (defaults when absent).
    design : Controller, str or PathLike
        See :func:`resolve_design`.
    monte_carlo : bool, optional
        Cross-check the module's ride quality by Monte Carlo (default True; False saves most of the ride's time).
    nonlinear_scenarios : tuple of str, optional
        Module scenarios to run on the nonlinear magnet (default all of :data:`SCENARIOS`); ``()`` also skips the
        12 modules on the nonlinear magnets.

    Returns
    -------
    VehicleStudy
        ``.failures`` (empty when the design holds on the vehicle), ``.stability``, ``.certificate``, ``.limits``,
        ``.nonlinear``, ``.ride`` and ``to_dict()`` (the JSON of ``maglev-opt vehicle --json``), all SI.

    Raises
    ------
    ProblemError
        When a simulation of the problem would exceed a cost cap.
    """
    from .jobs.costs import check_costs
    from .jobs.vehicle import vehicle_study as study

    check_costs(problem)
    controller = resolve_design(problem, design)
    return study(problem, controller, monte_carlo=monte_carlo, nonlinear_scenarios=tuple(nonlinear_scenarios))


def run(problem: Problem, out: str | os.PathLike, *, sweep: SweepOptions | None = None, progress: bool = True,
        settings: RunSettings | None = None) -> RunResult:
    """The whole study, as ``maglev-opt run``: every stage into ``out`` (summary.json, report.html, figures/).

    Parameters
    ----------
    problem : Problem
        The validated problem; ``out/problem.toml`` is its exact TOML, overrides included.
    out : str or PathLike
        The result directory, created if needed. It is locked while the run writes (a second writer, such as a
        ``maglev-opt run --out`` of the same folder, is refused).
    sweep : SweepOptions, optional
        How the sweep stage runs its points (executor, workers, scheduler, resume); only used when the problem
        has a ``[sweep]`` table. Default: locally, one worker.
    progress : bool, optional
        One line per stage on stderr (default True); False runs silently.
    settings : RunSettings, optional
        Which stages run (``stages``) and the vehicle stage's ``monte_carlo`` and ``nonlinear_scenarios``
        (:class:`~maglev_opt.jobs.run.RunSettings`, keyword-only). Default: every stage, as ``maglev-opt run``.

    Returns
    -------
    RunResult
        Every stage's typed result (``.stages``, ``.tune``, ``.certificate``, ``.vehicle``, ...), ``.status``,
        ``.exit_code`` (0 verified, 1 a design failure) and ``to_dict()`` (summary.json).

    Raises
    ------
    ProblemError
        When a simulation of the problem would exceed a cost cap.
    UsageError
        When another writer holds ``out``.
    """
    from .interrupts import claim_folder, release_folders
    from .jobs.costs import check_costs
    from .jobs.run import Progress
    from .report.run_figures import run_study

    check_costs(problem)
    out = Path(out)
    quiet = None if progress else Progress(problem.name, io.StringIO())
    claim_folder(out)  # a claim, not a folder_lock: the run's sweep stage locks the same folder inside it
    try:
        return run_study(problem, out, sweep=sweep, progress=quiet, settings=settings)
    finally:
        release_folders()


# --------------------------------------------------------------------------- responses


@dataclass(frozen=True, repr=False)
class Response:
    """One channel's loop in one scenario, from rest: time, inputs and outputs (SI), with their peaks and a plot.

    Returned by :func:`simulate`; signals are read as ``r["gap_error"]`` or ``r.gap_error`` (numpy arrays on the
    time grid ``r.t``).

    Attributes
    ----------
    problem : Problem
        The problem simulated.
    design : str
        Where the gains came from (``"analytic"``, ``"tuned"``, a file's stem).
    channel : str
        The controller channel whose loop this is (``"module"`` for a decentralized controller, else a rigid-body
        mode such as ``"heave"``).
    gains : tuple of float
        That channel's [Ka, Kv, Ki, Kf] (SI: s^2, s, 1/s, A/m).
    scenario : Scenario
        The piecewise-linear inputs (Fd in N, g in m).
    nonlinear : bool
        False: the linear loop, exact (matrix exponentials). True: one module on the nonlinear magnet
        F = K I^2 / z^2 with a saturating control coil (stiff ODE solver).
    t : ndarray
        Sample times (s).
    signals : dict of str to ndarray
        Every signal on ``t``: inputs ``Fd`` (N) and ``g`` (m); ``gap_error`` (m, guideway minus magnet: positive
        when the gap opens), ``coil_ampere_turns`` (A); linear only ``sc_ampere_turns`` (A), ``acceleration``
        (m/s^2), ``sc_ramp_rate`` (A/s); nonlinear only ``gap`` (m, the absolute air gap).
    units : dict of str to str
        The SI unit of each signal.
    result : object
        The simulation behind it: an :class:`maglev_opt.analysis.responses.Response` (linear) or a
        :class:`maglev_opt.vehicle.NonlinearResult` (``.passed``, ``.crashed``, ``.saturated``, ``.min_gap``).
    """

    problem: Problem
    design: str
    channel: str
    gains: tuple[float, ...]
    scenario: Scenario
    nonlinear: bool
    t: np.ndarray
    signals: dict = field(default_factory=dict)
    units: dict = field(default_factory=dict)
    result: Any = None

    def __repr__(self) -> str:
        kind = "nonlinear magnet" if self.nonlinear else "linear loop"
        return (f"Response({self.problem.name}: {self.design} design, {self.channel} channel, {self.scenario.name}, {kind}; "
                f"{self.t.size} samples to {self.t[-1]:.4g} s; signals {', '.join(self.signals)})")

    @property
    def names(self) -> tuple[str, ...]:
        """The names of the signals."""
        return tuple(self.signals)

    def __getitem__(self, name: str) -> np.ndarray:
        """A signal by name (SI).

        Parameters
        ----------
        name : str
            One of :attr:`names`.
        """
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"{name!r} is not a signal of this response; it has {', '.join(self.signals)}") from None

    def __getattr__(self, name: str) -> np.ndarray:
        signals = self.__dict__.get("signals")  # not self.signals: unpickling asks before the fields exist
        if signals is not None and name in signals:
            return signals[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def output(self, name: str) -> np.ndarray:
        """A signal by name (SI), as the report's figures read a response.

        Parameters
        ----------
        name : str
            One of :attr:`names`.
        """
        return self[name]

    def peak(self, name: str) -> tuple[float, float]:
        """(time in s, signed value in SI) of the largest magnitude of a signal over the scenario.

        Linear outputs give the tool's one exact peak (refined between samples on the exact derivative, as every
        report and limit reads it); inputs and the nonlinear magnet's signals give their largest sample.

        Parameters
        ----------
        name : str
            One of :attr:`names`.
        """
        if not self.nonlinear and name in self.result.system.output_names:
            return self.result.peak(name)
        values = self[name]
        k = int(np.argmax(np.abs(values)))
        return float(self.t[k]), float(values[k])

    def to_dataframe(self):
        """The signals as a pandas DataFrame indexed by time ``t`` (s), one column per signal (SI).

        Returns
        -------
        pandas.DataFrame

        Raises
        ------
        ImportError
            When pandas is not installed (maglev-opt does not depend on it).
        """
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("Response.to_dataframe needs pandas, which maglev-opt does not depend on; fix: pip install "
                              "pandas, or read the numpy arrays response.t and response[name]") from None
        frame = pd.DataFrame({name: np.asarray(v) for name, v in self.signals.items()}, index=pd.Index(self.t, name="t"))
        frame.attrs["units"] = dict(self.units, t="s")
        return frame

    def plot(self, path: str | os.PathLike | None = None, *, title: str | None = None):
        """Gap error and control-coil ampere-turns against time, in the problem's display units.

        Parameters
        ----------
        path : str or PathLike, optional
            Save the figure there too (the format from the suffix: ``.png``, ``.svg``, ``.pdf``).
        title : str, optional
            The figure's title (default: problem, design, channel, scenario and model).

        Returns
        -------
        matplotlib.figure.Figure
            The figure (drawn by :func:`maglev_opt.report.figures.design_comparison`, the report's own); the coil
            limit is drawn where the response comes near it.
        """
        from .report.figures import design_comparison

        d = self.problem.display
        kind = "nonlinear magnet" if self.nonlinear else "linear loop"
        title = title or f"{self.problem.name}: {self.design} design, {self.channel} channel ({kind})"
        fig = design_comparison({self.design: {self.scenario.name: self}}, d.length, d.ampere_turns,
                                self.problem.limits.coil_ampere_turns, title)
        if path is not None:
            fig.savefig(os.fspath(path), dpi=120, bbox_inches="tight")
        return fig


def simulate(problem: Problem, design: Controller | str | os.PathLike, scenario: str, *, nonlinear: bool = False,
             channel: str | None = None, samples_per_second: float = 2000.0) -> Response:
    """One channel's loop in one of the problem's scenarios, from rest.

    Parameters
    ----------
    problem : Problem
        The validated problem; its ``[scenarios.*]`` give the inputs (change them with :meth:`Problem.with_`,
        e.g. ``p.with_(scenarios__gust__force="20 kN")``).
    design : Controller, str or PathLike
        See :func:`resolve_design`.
    scenario : str
        ``"gust"`` (step force Fd), ``"descent"`` (guideway ramp), ``"step"`` (guideway step) or ``"combined"``
        (the three at once, with the signs all positive: the reports' metric is the worst over the sign patterns).
    nonlinear : bool, optional
        False (default): the linear loop, exact. True: one module on the nonlinear magnet with a saturating coil;
        only a decentralized controller's ``module`` channel closes that loop (a modal channel is a rigid-body
        mode of the car: see :func:`vehicle_study` for the 12 modules on the nonlinear magnets).
    channel : str, optional
        The channel whose loop is simulated; default the lead channel (``heave`` of a modal controller, the loop
        the gust and the uniform guideway reach; ``module`` of a decentralized one).
    samples_per_second : float, optional
        Sampling of the linear response (1/s; default 2000, every breakpoint of the inputs is a sample too). Peaks
        of the linear outputs are exact whatever the sampling.

    Returns
    -------
    Response

    Raises
    ------
    ValueError
        An unknown scenario or channel, or ``nonlinear=True`` on a loop without a nonlinear magnet (a modal channel,
        or a problem without ``plant.nominal_gap``).
    ProblemError
        When a simulation of the problem would exceed a cost cap.
    """
    from .analysis.responses import simulate as exact
    from .analysis.responses import worksheet_scenarios
    from .jobs.costs import check_costs
    from .model.loop_model import loop_model

    scenarios = worksheet_scenarios(problem)
    if scenario not in scenarios:
        raise ValueError(f"{scenario!r} is not a scenario: use one of {', '.join(scenarios)} "
                         "(change their inputs with p.with_(scenarios__gust__force=...) and the like)")
    check_costs(problem)
    controller = resolve_design(problem, design)
    if channel is None:
        index = controller.lead
    elif channel in controller.names:
        index = controller.names.index(channel)
    else:
        raise ValueError(f"{channel!r} is not a channel of this {controller.structure} controller: use one of "
                         f"{', '.join(controller.names)}")
    ch, gains = controller.channels[index], tuple(controller.gains[index])
    model = dataclasses.replace(loop_model(problem), plant=ch.plant)
    inputs_of = scenarios[scenario]
    common = dict(problem=problem, design=controller.design, channel=ch.name, gains=gains, scenario=inputs_of, nonlinear=nonlinear)
    if not nonlinear:
        r = exact(model.closed_loop(gains), inputs_of, samples_per_second=float(samples_per_second))
        signals = {name: r.output(name) for name in r.system.output_names}
        return Response(t=r.t, signals=_with_inputs(inputs_of, r.t, signals), units=_units(signals), result=r, **common)
    if not ch.plant.has_nonlinear_model:
        why = (f"the {ch.name} channel is a rigid-body mode of the car, not one module's magnet (use "
               "mo.vehicle_study for the 12 modules on the nonlinear magnets, or controller.structure=\"decentralized\")"
               if ch.mode is not None else "the problem has no nonlinear magnet (give plant.nominal_gap)")
        raise ValueError(f"nonlinear=True simulates one module on its nonlinear magnet, and {why}")
    from .vehicle import simulate_nonlinear_module

    r = simulate_nonlinear_module(model.structure, list(gains), ch.plant, list(model.loop_parameters), inputs_of,
                                  problem.limits.coil_ampere_turns)
    signals = {"gap": r.gap, "gap_error": r.gap - r.nominal_gap, "coil_ampere_turns": r.coil}
    return Response(t=r.t, signals=_with_inputs(inputs_of, r.t, signals), units=_units(signals), result=r, **common)


def _with_inputs(scenario: Scenario, t: np.ndarray, signals: dict) -> dict:
    """The scenario's inputs (Fd, g) on ``t`` ahead of the outputs."""
    values = np.asarray(scenario.values, dtype=float)
    inputs = {name: np.interp(t, scenario.times, values[:, j]) for j, name in enumerate(("Fd", "g"))}
    return {**inputs, **signals}


def _units(signals: dict) -> dict:
    return {name: SIGNAL_UNITS[name] for name in ("Fd", "g", *signals)}
