"""The limits of a digital design on its sampled loop: at every model of the set, and against the sample rate.

The law is fixed (a controller does not know the plant it meets); the plant varies over the problem's model set
(nominal and box corners; a modal channel's box as its mode sees it, as its tuner poses it). The limits are the
continuous tuner's, read on the sampled-data loop: stability (the spectral radius, strictly below 1), Ms and the
margins of L(z), the coil current of the unsaturated loop, the superconducting ramp rate (the held command's
increment over a period) and the gap bounds, every scenario's worst sign pattern, decided with no tolerance. A
normal-conducting magnet's limits are its own (:func:`~maglev_opt.analysis.limits.magnet_limits`: the current's
swing, the chopper's voltage, the flux density, the current's rate), on the unsaturated loop as the coil's are.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..analysis.check import Posing
from ..analysis.limits import magnet_limits
from ..analysis.responses import worksheet_scenarios
from ..analysis.sampled import LinearOutputs, linear_sampled_outputs
from ..model.loop_model import loop_model
from ..model.sampled import sampled_loop
from ..model.uncertainty import UncertaintyBox, mode_models, model_set
from ..problem import Problem
from ..results import Limit, LimitKey
from .digital import digital_law, loop_margins

#: The sample rates of :func:`sample_rate_sweep` (Hz).
SWEEP_RATES_HZ = (1000.0, 1500.0, 2000.0, 2500.0, 3000.0, 4000.0, 5000.0, 6000.0, 8000.0, 10000.0, 12000.0, 16000.0)


def limit_values(problem: Problem, rob: dict, peaks: dict) -> list[tuple]:
    """(key, value, bound, sense, unit) on one sampled loop: Ms, the margins, coil, gap and superconducting ramp rate.

    Not evaluated here: the damping minimum and decay rate (pole figures of the continuous loop; the sampled
    loop's stability is the spectral-radius row).
    """
    c = problem.section("constraints")
    rows = []

    def add(key, value, bound, sense, unit):
        if bound and value is not None:
            rows.append((key, value, bound, sense, unit))

    if rob:
        add(LimitKey("Ms"), rob["Ms"], c.max_sensitivity, "upper", "1")
        add(LimitKey("phase_margin"), rob["phase_margin"], c.phase_margin, "lower", "rad")
        add(LimitKey("delay_margin"), rob["delay_margin"], c.delay_margin, "lower", "s")
        add(LimitKey("gain_margin_upper"), rob["gain_margin_upper"], c.gain_margin_upper, "lower", "1")
        add(LimitKey("gain_margin_lower"), rob["gain_margin_lower"], c.gain_margin_lower, "upper", "1")
    if problem.section("magnet").normal_conducting:
        # the magnet's own limits (analysis.limits.magnet_limits) on the unsaturated loop: the current the magnet carries
        # (the law's command, which leads it, may reach its range first: the export's scenarios count those samples)
        for kind, bound, unit in magnet_limits(problem):
            for name, p in peaks.items():
                add(LimitKey(kind, name), p[f"peak_{kind}"], bound, "upper", unit)
    if c.coil_limit_scenarios == "all" and not problem.section("magnet").normal_conducting:
        for name, p in peaks.items():
            # the coil current of the unsaturated loop, the quantity the continuous tuner limits: within it, nothing saturates
            add(LimitKey("coil_current", name), p["peak_coil_current_linear"], problem.limits.coil_ampere_turns, "upper", "A")
    ramp = problem.limits.superconductor_ramp_rate
    for name, p in peaks.items():
        if "peak_sc_ramp_rate" in p:
            add(LimitKey("sc_ramp_rate", name), p["peak_sc_ramp_rate"], ramp, "upper", "A/s")
    for name, bound in (("gust", c.gust_gap), ("descent", c.descent_gap), ("step", c.step_gap), ("combined", c.combined_gap)):
        if name in peaks:
            add(LimitKey("gap_error", name), peaks[name]["peak_gap_error"], bound, "upper", "m")
    return rows


def discrete_check(problem: Problem, gains, sample_rate_hz: float, crossover: float | None, *,
                   scenario_horizon: float | None = None, nominal_only: bool = False, channel=None) -> list[dict]:
    """The limits of :func:`limit_values` on the sampled loop at every model of the problem's set (nominal and box
    corners; not the vehicle modes), worst model each, rows as ``Limit.to_dict``; for a ``channel`` with a mode (a
    :class:`~maglev_opt.vehicle.Channel` of a modal controller), its models as its tuner poses them (the box as its
    mode sees it).

    The law is :func:`~.digital.digital_law` of ``gains`` pre-warped at ``crossover``. Stability is the first row:
    the largest spectral radius over the models, strictly below 1. Peaks are at the samples of the unsaturated loop
    (the inter-sample excess is measured separately).
    """
    figures = _model_figures(problem, gains, sample_rate_hz, crossover, scenario_horizon, nominal_only, channel)
    return _worst_rows(problem, figures)


def _model_figures(problem: Problem, gains, sample_rate_hz: float, crossover: float | None, scenario_horizon: float | None,
                   nominal_only: bool, channel) -> list[tuple]:
    """(spectral radius, margins, scenario peaks) of the sampled loop at each model of :func:`discrete_check`'s set, in
    order (the nominal first); margins and peaks None where the loop is unstable."""
    model = loop_model(problem)
    ctrl = problem.section("controller")
    box = UncertaintyBox.from_uncertainty(problem.section("uncertainty"), coil_lag=model.structure.coil_lag)
    scenarios = worksheet_scenarios(problem)
    mode = None if channel is None else channel.mode
    factors = model_set(box) if mode is None else mode_models(box, mode.mass_factor, mode.passive_stiffness, mode.load_scale)
    out = []
    for fm, fk, fi in factors[:1] if nominal_only else factors:
        p = model.plant
        plant = dataclasses.replace(p, mass=p.mass * fm, stiffness=p.stiffness * fk, current_gain=p.current_gain * fi)
        loop = sampled_loop(model, sample_rate_hz, ctrl.computation_delay, plant=plant)
        law = digital_law(problem, gains, loop.period, crossover)
        rob, rho, _ = loop_margins(loop, law)
        if rho >= 1:
            out.append((rho, None, None))
            continue
        peaks = {}
        # built once for the model's scenarios and their sign patterns; a normal-conducting magnet's voltage and current
        # rate jump with the held command, so their right limits after each new command are read too
        outputs = LinearOutputs(loop, law, right_limits=model.structure.normal_conducting)
        for name, sc in scenarios.items():
            horizon = None if scenario_horizon is None else min(scenario_horizon, sc.horizon)
            # A scenario's peak is the worst over its sign patterns (the combined scenario's worst signs).
            ys = [outputs.of(s, horizon) for s in (sc, *sc.variants)]
            peaks[name] = _peaks(loop, ys)
        out.append((rho, rob, peaks))
    return out


def _peaks(loop, ys: list[np.ndarray]) -> dict:
    """One scenario's peaks at the samples, the worst of its sign patterns' outputs ``ys``: the gap error and the coil's
    ampere-turns, and the superconducting ramp rate (the held command's increment over one period); a normal-conducting
    magnet's the current's swing, the chopper's voltage, the flux density and the current's rate, each at the samples and
    just after every new command (where the voltage and the current rate jump)."""
    def peak(column):
        return max(float(np.max(np.abs(y[:, column]))) for y in ys)

    names = loop.output_names
    if "voltage" in names:
        # each output at the samples and just after each new command (LinearOutputs with right_limits: the second block)
        def both(k):
            return max(peak(names.index(k)), peak(len(names) + names.index(k)))

        return {"peak_gap_error": both("gap_error"), "peak_coil_current_linear": both("coil_ampere_turns"),
                "peak_current_swing": both("coil_ampere_turns"), **{f"peak_{k}": both(k) for k in ("voltage", "flux_density", "current_rate")}}
    return {"peak_gap_error": peak(0), "peak_coil_current_linear": peak(1),
            "peak_sc_ramp_rate": max(float(np.max(np.abs(np.diff(y[:, 2])))) for y in ys) / loop.period}


def _worst_rows(problem: Problem, figures: list[tuple]) -> list[dict]:
    """:func:`discrete_check`'s rows from the figures of its models (:func:`_model_figures`): worst model each."""
    worst: dict[LimitKey, tuple] = {}
    radius, radius_model = 0.0, 0
    for i, (rho, rob, peaks) in enumerate(figures):
        if rho >= radius:
            radius, radius_model = rho, i
        if rho >= 1:
            continue
        for key, value, bound, sense, unit in limit_values(problem, rob, peaks):
            old = worst.get(key)
            if old is None or (value > old[1] if sense == "upper" else value < old[1]):
                worst[key] = (i, value, bound, sense, unit)
    rows = [Limit.check(LimitKey("spectral_radius"), radius, 1.0, "upper", "1", strict=True, model=radius_model).to_dict()]
    if radius < 1:
        rows += [Limit.check(key, v, b, sense, unit, model=i).to_dict() for key, (i, v, b, sense, unit) in worst.items()]
    return rows


def continuous_check(problem: Problem, gains, mode=None) -> list[dict]:
    """The pure check of the continuous loop (a modal channel's ``mode``: that channel's posing), every limit with its
    value's stated accuracy to spare, rows as ``Limit.to_dict``."""
    return [c.to_dict() for c in Posing.of(problem, channel=mode).check(gains).limits]


def channel_rate_sweep(problem: Problem, gains, crossover: float | None, rates=None, *, channel=None) -> dict:
    """One loop's margins, coil peak and every limit (every model of its set) against the sample rate; the lowest rate
    from which every rate of the sweep meets every limit. ``channel``: its loop, at its plant and models (default: the
    module loop). The rates are independent: they run on the cores (:func:`~maglev_opt.parallel.fork_map`)."""
    from ..parallel import fork_map

    model = loop_model(problem)
    ctrl = problem.section("controller")
    step = worksheet_scenarios(problem)["step"]

    def row(fs):
        loop = sampled_loop(model, fs, ctrl.computation_delay, plant=None if channel is None else channel.plant)
        law = digital_law(problem, gains, loop.period, crossover)
        rob, rho, _ = loop_margins(loop, law)
        coil = float(np.max(np.abs(linear_sampled_outputs(loop, law, step)[:, 1]))) if rho < 1 else None
        figures = _model_figures(problem, gains, fs, crossover, None, False, channel)
        # the nominal model is the set's first: its rows are discrete_check(..., nominal_only=True)'s
        limits, nominal = _worst_rows(problem, figures), _worst_rows(problem, figures[:1])
        return {"sample_rate_hz": fs, "spectral_radius": rho, "stable": rho < 1,
                **{k: rob.get(k) for k in ("Ms", "phase_margin", "delay_margin", "gain_margin_upper", "gain_margin_lower")},
                "peak_coil_step": coil, "limits_met": all(r["satisfied"] for r in limits),
                "failed": [r["name"] for r in limits if not r["satisfied"]],
                "limits_met_nominal": all(r["satisfied"] for r in nominal),
                "failed_nominal": [r["name"] for r in nominal if not r["satisfied"]]}

    rows = fork_map(row, list(SWEEP_RATES_HZ if rates is None else rates))
    return _sweep_summary(rows, "margins and coil peak: nominal plant; limits: worst over every model of the set")


def sample_rate_sweep(problem: Problem, digital, rates=None) -> dict:
    """:func:`channel_rate_sweep` of every channel of a digital controller (:class:`~.digital_controller.DigitalController`),
    each its continuous gains discretized at each rate, pre-warped at its own crossover: the rate the design needs
    without retuning.

    A controller of one channel gives that channel's sweep. With several, a rate meets the limits when every channel
    does; the rows' margins and coil peak are the worst channel's (largest Ms and coil, smallest margins), each
    channel's sweep is under ``channels``.
    """
    per = {ch.name: channel_rate_sweep(problem, d.gains, d.crossover, rates, channel=ch) for ch, d in zip(digital.channels, digital.loops)}
    if len(per) == 1:
        return next(iter(per.values()))
    rows = []
    for i, first in enumerate(next(iter(per.values()))["rows"]):
        each = {name: s["rows"][i] for name, s in per.items()}
        row = {"sample_rate_hz": first["sample_rate_hz"], "spectral_radius": max(r["spectral_radius"] for r in each.values())}
        row["stable"] = row["spectral_radius"] < 1
        for key, worst in (("Ms", max), ("phase_margin", min), ("delay_margin", min), ("gain_margin_upper", min),
                           ("gain_margin_lower", max), ("peak_coil_step", max)):
            values = [r[key] for r in each.values()]
            row[key] = None if any(v is None for v in values) else worst(values)
        for key in ("limits_met", "limits_met_nominal"):
            row[key] = all(r[key] for r in each.values())
        for key in ("failed", "failed_nominal"):
            row[key] = [f"{name}: {f}" for name, r in each.items() for f in r[key]]
        rows.append(row)
    out = _sweep_summary(rows, "per channel at its plant; margins and coil peak: the worst channel's nominal plant; "
                               "limits: every channel, worst over its models")
    out["channels"] = per
    return out


def _sweep_summary(rows: list[dict], models: str) -> dict:
    """The sweep's rows with the lowest rate from which every rate of the sweep meets the limits (every model; nominal)."""
    def lowest(key):
        found = None
        for r in reversed(rows):
            if not r[key]:
                break
            found = r["sample_rate_hz"]
        return found

    return {"rows": rows, "lowest_rate_meeting_limits_hz": lowest("limits_met"),
            "lowest_rate_meeting_limits_nominal_hz": lowest("limits_met_nominal"),
            "rates_meeting_limits_hz": [r["sample_rate_hz"] for r in rows if r["limits_met"]], "models": models}


__all__ = ["SWEEP_RATES_HZ", "channel_rate_sweep", "continuous_check", "discrete_check", "limit_values", "sample_rate_sweep"]
