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

__all__ = ["SCENARIOS", "Response", "certify_design", "closed_form", "compare", "load_problem", "resolve_design",
           "run", "simulate", "tune", "vehicle_study"]

#: The scenarios of every problem (``[scenarios.*]``; ``combined`` is the three at once).
SCENARIOS = ("gust", "descent", "step", "combined")
#: SI unit of every signal of a :class:`Response`.
SIGNAL_UNITS = {"Fd": "N", "g": "m", "gap": "m", "gap_error": "m", "coil_ampere_turns": "A", "sc_ampere_turns": "A",
                "acceleration": "m/s^2", "sc_ramp_rate": "A/s",
                # a normal-conducting magnet's circuit (the loop's outputs, and the nonlinear module's coil current)
                "voltage": "V", "flux_density": "T", "current_rate": "A/s", "current": "A"}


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

    def plot(self, path: str | os.PathLike | None = None, *, ax=None, label: str | None = None,
             signals: str | tuple[str, ...] | None = None, title: str | None = None):
        """Gap error and control-coil ampere-turns against time, in the problem's display units.

        Without ``ax`` (and ``signals``) it draws the report's own figure; with ``ax`` it draws one line per
        signal into the given axes, so that several responses share a plot (:func:`compare` does that for a list)::

            ax = mo.simulate(p, "analytic", "gust").plot(ax=ax, label="closed form")
            mo.simulate(p, tuned.design, "gust").plot(ax=ax, label="tuned")

        Parameters
        ----------
        path : str or PathLike, optional
            Save the figure there too (the format from the suffix: ``.png``, ``.svg``, ``.pdf``).
        ax : matplotlib Axes or array of Axes, optional
            Draw into these (one signal per Axes) instead of a new figure. A single Axes gets ``gap_error`` unless
            ``signals`` says otherwise; an array of two gets gap error and coil ampere-turns.
        label : str, optional
            The legend label of this response's lines (default: the design, ``r.design``).
        signals : str or tuple of str, optional
            The signals to draw (:attr:`names`), one per Axes; given without ``ax``, a new figure of one Axes per
            signal is made (default: ``("gap_error", "coil_ampere_turns")``).
        title : str, optional
            The title (default: problem, design, channel, scenario and model; with ``ax``, none unless given).

        Returns
        -------
        matplotlib.figure.Figure or Axes
            Without ``ax``: the new figure (without ``signals``, drawn by
            :func:`maglev_opt.report.figures.design_comparison`, the report's own, the coil limit drawn where the
            response comes near it). With ``ax``: ``ax`` itself, drawn into.

        Raises
        ------
        ValueError
            A signal this response does not have, or not as many signals as Axes.
        """
        kind = "nonlinear magnet" if self.nonlinear else "linear loop"
        default_title = f"{self.problem.name}: {self.design} design, {self.channel} channel ({kind})"
        if ax is None and signals is None:
            from .report.figures import design_comparison

            d = self.problem.display
            fig = design_comparison({label or self.design: {self.scenario.name: self}}, d.length, d.ampere_turns,
                                    self.problem.limits.coil_ampere_turns, title or default_title)
            result = fig
        elif ax is None:
            names = _signal_names(signals, None)
            fig, axes = _new_axes(len(names))
            _draw(axes, [(label or self.design, self)], names, self.problem.display)
            fig.suptitle(title or f"{default_title}, {self.scenario.name}")
            fig.tight_layout()
            result = fig
        else:
            axes = np.ravel(np.asarray(ax, dtype=object))
            _draw(axes, [(label or self.design, self)], _signal_names(signals, len(axes)), self.problem.display)
            if title is not None:
                axes[0].set_title(title)
            fig, result = axes[0].figure, ax
        if path is not None:
            fig.savefig(os.fspath(path), dpi=120, bbox_inches="tight")
        return result


#: How each signal is named on an axis.
SIGNAL_LABELS = {"Fd": "disturbance force", "g": "guideway position", "gap": "air gap", "gap_error": "gap error",
                 "coil_ampere_turns": "coil", "sc_ampere_turns": "superconducting coil", "acceleration": "acceleration",
                 "sc_ramp_rate": "superconductor ramp rate"}
#: What :func:`compare` and :meth:`Response.plot` draw unless told.
DEFAULT_SIGNALS = ("gap_error", "coil_ampere_turns")


def _signal_names(signals, count: int | None) -> tuple[str, ...]:
    """The signals to draw into ``count`` Axes (None: as many Axes as signals)."""
    if signals is None:
        if count is not None and count > len(DEFAULT_SIGNALS):
            raise ValueError(f"{count} Axes and no signals: pass signals= with one signal name per Axes")
        return DEFAULT_SIGNALS[:count] if count is not None else DEFAULT_SIGNALS
    names = (signals,) if isinstance(signals, str) else tuple(signals)
    if not names:
        raise ValueError("signals is empty: name at least one signal, e.g. signals=('gap_error',)")
    if count is not None and len(names) != count:
        raise ValueError(f"{len(names)} signal(s) ({', '.join(names)}) for {count} Axes: give one signal per Axes")
    return names


def _new_axes(count: int):
    """(figure, ``count`` Axes stacked on one time axis): made by the report, the one layer that imports matplotlib."""
    from .report.figures import response_axes

    return response_axes(count)


def _draw(axes, labelled: list, names: tuple[str, ...], display) -> None:
    """One line per (label, Response) on each Axes (one signal per Axes), in ``display``'s units; labels and legend.

    Only methods of the Axes given: the library imports no matplotlib (figures are the report's, tests/test_imports.py).
    """
    from .results import display_scale

    for _, r in labelled:
        missing = [n for n in names if n not in r.signals]
        if missing:
            raise ValueError(f"{', '.join(map(repr, missing))} is not a signal of the response {r!r}; it has "
                             f"{', '.join(r.signals)}")
    for axis, name in zip(axes, names):
        factor, unit = display_scale(SIGNAL_UNITS[name], display)
        for label, r in labelled:
            axis.plot(r.t, factor * np.asarray(r.signals[name], dtype=float), label=label)
        axis.set_ylabel(f"{SIGNAL_LABELS.get(name, name)} [{unit}]")
        axis.set_xlabel("time [s]")
        axis.grid(True, alpha=0.3)
        axis.legend(loc="best", fontsize=8)


def compare(responses: Mapping[str, Response] | list[Response], *, signals: str | tuple[str, ...] = DEFAULT_SIGNALS,
            title: str | None = None, path: str | os.PathLike | None = None):
    """Several responses overlaid on shared axes, one Axes per signal, in display units: two designs side by side.

    ::

        mo.compare({"closed form": mo.simulate(p, "analytic", "gust"),
                    "tuned": mo.simulate(p, tuned.design, "gust")}, path="gust.png")

    Parameters
    ----------
    responses : mapping of str to Response, or list of Response
        What :func:`simulate` returned; a mapping's keys are the legend labels. A list is labelled by what tells
        its responses apart (design, channel, scenario, problem, linear or nonlinear).
    signals : str or tuple of str, optional
        The signals to draw, one Axes each, sharing the time axis (default gap error and coil ampere-turns).
    title : str, optional
        The figure's title (default: what the responses have in common).
    path : str or PathLike, optional
        Save the figure there too (the format from the suffix: ``.png``, ``.svg``, ``.pdf``).

    Returns
    -------
    matplotlib.figure.Figure
        In the display units of the first response's problem (``[display]``: the worksheet's in and kA_turn); the
        coil limit (when the responses share one) is drawn where a response comes near it.

    Raises
    ------
    ValueError
        No responses, or a signal one of them does not have.
    TypeError
        Something other than a Response among them.
    """
    labelled = _labelled(responses)
    names = _signal_names(signals, None)
    first = labelled[0][1]
    fig, axes = _new_axes(len(names))
    _draw(axes, labelled, names, first.problem.display)
    coil_limits = {r.problem.limits.coil_ampere_turns for _, r in labelled}
    if "coil_ampere_turns" in names and len(coil_limits) == 1:
        from .results import display_scale

        limit = coil_limits.pop()
        peak = max(float(np.max(np.abs(r.signals["coil_ampere_turns"]))) for _, r in labelled)
        if peak > 0.5 * limit:  # far away it would flatten the curves, as in the report
            factor, _ = display_scale(SIGNAL_UNITS["coil_ampere_turns"], first.problem.display)
            axis = axes[names.index("coil_ampere_turns")]
            for sign in (1, -1):
                axis.axhline(sign * factor * limit, color="tab:red", ls="--", lw=0.8, label="coil limit" if sign > 0 else None)
            axis.legend(loc="best", fontsize=8)
    fig.suptitle(title or _common_title(r for _, r in labelled))
    fig.tight_layout()
    if path is not None:
        fig.savefig(os.fspath(path), dpi=120, bbox_inches="tight")
    return fig


def _describe(r: Response) -> dict[str, str]:
    return {"problem": r.problem.name, "design": r.design, "channel": f"{r.channel} channel", "scenario": r.scenario.name,
            "model": "nonlinear magnet" if r.nonlinear else "linear loop"}


def _labelled(responses) -> list[tuple[str, Response]]:
    """(label, Response) pairs: a mapping's own keys, else what tells the responses of a list apart."""
    if isinstance(responses, Response):
        responses = [responses]
    pairs = [(str(k), v) for k, v in responses.items()] if isinstance(responses, Mapping) else [(None, v) for v in responses]
    if not pairs:
        raise ValueError("no responses to compare: pass a list of mo.simulate(...) results or a dict label -> response")
    for _, r in pairs:
        if not isinstance(r, Response):
            raise TypeError(f"compare takes Responses (what mo.simulate returns), not {type(r).__name__}")
    if pairs[0][0] is not None:
        return pairs
    described = [_describe(r) for _, r in pairs]
    differ = [k for k in described[0] if len({d[k] for d in described}) > 1]
    labels = [", ".join(d[k] for k in differ) or d["design"] for d in described]
    seen: dict[str, int] = {}
    for label in labels:
        seen[label] = seen.get(label, 0) + 1
    count: dict[str, int] = {}
    out = []
    for label, (_, r) in zip(labels, pairs):
        if seen[label] > 1:  # the same design twice (on p and p.with_(...)): told apart by their order
            count[label] = count.get(label, 0) + 1
            label = f"{label} #{count[label]}"
        out.append((label, r))
    return out


def _common_title(responses) -> str:
    """What every response shares: "worksheet: heave channel, gust, linear loop"."""
    described = [_describe(r) for r in responses]
    common = {k: v for k, v in described[0].items() if all(d[k] == v for d in described)}
    rest = ", ".join(v for k, v in common.items() if k != "problem")
    if "problem" in common:
        return f"{common['problem']}: {rest}" if rest else common["problem"]
    return rest or "responses"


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
                                  problem.limits.coil_ampere_turns, coil=model.coil)
    signals = {"gap": r.gap, "gap_error": r.gap - r.nominal_gap, "coil_ampere_turns": r.coil}
    if r.voltage is not None:  # a normal-conducting magnet's circuit
        signals.update(voltage=r.voltage, current=r.current, flux_density=r.flux_density)
    return Response(t=r.t, signals=_with_inputs(inputs_of, r.t, signals), units=_units(signals), result=r, **common)


def _with_inputs(scenario: Scenario, t: np.ndarray, signals: dict) -> dict:
    """The scenario's inputs (Fd, g) on ``t`` ahead of the outputs."""
    values = np.asarray(scenario.values, dtype=float)
    inputs = {name: np.interp(t, scenario.times, values[:, j]) for j, name in enumerate(("Fd", "g"))}
    return {**inputs, **signals}


def _units(signals: dict) -> dict:
    return {name: SIGNAL_UNITS[name] for name in ("Fd", "g", *signals)}
