"""The exported digital law on the 12-module car (physics mode): the sampled-data car, linear and on the nonlinear
magnets, the physical scenarios with every module's limits, anti-windup on the passing step, and the compiled C
flown on the car.

The car is :func:`~maglev_opt.vehicle.sampled_car`: the analog car, a zero-order hold on every module's commands,
the loop delay in samples. The law is every module's (:class:`~maglev_opt.model.sampled.VehicleLaw`): the
decentralized controller's module law once per module, or the modal controller's central step.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..codegen import HOST_TOLERANCE, c_step, compile_host, law_disagreement, recording
from ..model.loop_model import loop_model
from ..model.sampled import VehicleLaw
from ..parallel import fork_map
from ..problem import Problem
from ..results import Limit, LimitKey, first_of_extreme
from .anti_windup import anti_windup_scenario, saturating_step

#: The car's small-signal check: the nonlinear car with the discrete law against the linear sampled-data car on the
#: passing step divided by this (the magnets' curvature is what is left: it grows tenfold with a tenfold input).
CAR_SMALL_SIGNAL_SCALE = 1000.0
CAR_DELAY_MODEL = ("exact: the loop delay in samples (computation delay + whole samples of loop.delay in the hold's buffer, "
                   "its fraction by splitting the period), no Pade")
CAR_UNITS = {"peak_gap_error": "m", "peak_coil_current": "A", "peak_coil_command": "A", "peak_coil_command_unsaturated": "A",
             "peak_coil_current_unsaturated": "A",
             "peak_sc_current": "A", "peak_sc_ramp_rate": "A/s", "min_gap": "m", "contact_time": "s", "arrival_times": "s",
             "height_along_axis": "m", "speed": "m/s", "horizon": "s", "samples_at_or_beyond_limit": "1 (samples)",
             "small_signal": "1 (relative to the linear car's peak)", "t": "s", "gap_error": "m", "coil_command": "A",
             "sc_current": "A", "peak_current_swing_unsaturated": "A", "peak_voltage_unsaturated": "V",
             "peak_flux_density_unsaturated": "T", "peak_current_rate_unsaturated": "A/s",
             "peak_chopper_command": "A"}  # a voltage-driven chopper's: V (car_study sets it)


class FlownCar(NamedTuple):
    """What :func:`car_study` flew the law on, for the C to fly the same (:func:`car_host_proof`)."""

    car: object  # the sampled car (maglev_opt.vehicle.SampledCar)
    scenarios: dict  # the physical scenarios, by name
    plant: object  # the nonlinear magnets' operating point, or None (not flown nonlinear)


def _car_run(car, law: VehicleLaw, scenario, plant=None, step=None):
    from ..vehicle import simulate_sampled_car

    return simulate_sampled_car(car, law.step if step is None else step, scenario, controller_states=law.n_channels, plant=plant)


def _car_entry(car, law: VehicleLaw, run, unsat) -> dict:
    """Per-module peaks of one car run (``unsat``: the same scenario with the law unsaturated, when ``run`` saturated)."""
    per = lambda a: [float(v) for v in a]  # noqa: E731
    cmd = np.max(np.abs(run.coil_command), axis=0)
    saturated = law.saturated(run.coil_command, run.sc_command)
    if car.car.normal_conducting:
        # a chopper's held command, and the magnet's own signals of the law unsaturated (the quantities its limits read)
        linear = unsat if unsat is not None else run
        entry = {"peak_gap_error": per(run.peak_gap_error), "peak_coil_current": per(run.peak_coil), "peak_chopper_command": per(cmd),
                 "peak_current_swing_unsaturated": per(linear.peaks["coil"]),
                 **{f"peak_{k}_unsaturated": per(linear.peaks[k]) for k in ("voltage", "flux_density", "current_rate")},
                 "samples_at_or_beyond_limit": int(np.sum(np.any(saturated, axis=1))), "saturated": bool(np.any(saturated)),
                 "steps": int(len(run.t) - 1)}
        return entry
    entry = {"peak_gap_error": per(run.peak_gap_error), "peak_coil_current": per(run.peak_coil), "peak_coil_command": per(cmd),
             "peak_coil_command_unsaturated": per(np.max(np.abs(unsat.coil_command), axis=0)) if unsat is not None else per(cmd),
             "peak_coil_current_unsaturated": per(unsat.peak_coil) if unsat is not None else per(run.peak_coil),
             "peak_sc_current": per(np.max(np.abs(run.sc), axis=0)), "peak_sc_ramp_rate": per(run.sc_ramp_rate(car.period)),
             "samples_at_or_beyond_limit": int(np.sum(np.any(saturated, axis=1))), "saturated": bool(np.any(saturated)),
             "steps": int(len(run.t) - 1)}
    if run.nonlinear:
        entry.update(min_gap=per(run.min_gap), contact_time=run.contact_time, failed_module=run.failed_module,
                     levitation_held=run.contact_time is None)
    return entry


def _car_limits(problem: Problem, model_name: str, entry: dict, scenario: str, nominal_gap: float | None) -> list[dict]:
    """The problem's per-module limits in one car scenario (worst module each, no tolerance): the gap bound of the scenario
    ([constraints] gust_gap, descent_gap, step_gap for the passing step), the coil limit on the unsaturated law's coil
    current (the quantity the tuner limits), the superconductor ramp rate (the held command's increment over a period),
    and on the nonlinear car the smallest air gap (above rail contact at CONTACT x the nominal gap, strictly)."""
    from ..vehicle import CONTACT

    lim = problem.section("constraints")
    gap_bound = {"gust": lim.gust_gap, "descent": lim.descent_gap, "step_passing": lim.step_gap}.get(scenario, 0.0)
    coil = problem.limits.coil_ampere_turns if lim.coil_limit_scenarios == "all" else 0.0
    rows = []

    def worst(kind, values, bound, unit, sense="upper", strict=False):
        i = first_of_extreme(values, largest=sense == "upper")  # the first of mirror-image modules that tie to rounding
        extreme = float(np.max(values) if sense == "upper" else np.min(values))
        key = LimitKey(kind, scenario, module=i + 1, car=model_name)
        rows.append(dict(Limit.check(key, extreme, bound, sense, unit, strict=strict, active=False).to_dict(),
                         scenario=scenario, module=i + 1, car_model=model_name, delay_model=CAR_DELAY_MODEL))

    if gap_bound > 0:
        worst("gap_error", entry["peak_gap_error"], gap_bound, "m")
    if problem.section("magnet").normal_conducting:
        # the magnet's own limits at every magnet, on the law unsaturated: the current the magnet carries (the law's
        # command, which leads it, may reach its range first: the entry's saturated and samples_at_or_beyond_limit)
        from ..analysis.limits import magnet_limits

        for kind, bound, unit in magnet_limits(problem):
            worst(kind, entry[f"peak_{kind}_unsaturated"], bound, unit)
        return rows
    if coil > 0:
        # the coil's ampere-turns with the law unsaturated, the quantity the tuner, the vehicle stage and the sampled loop's
        # check limit (the saturating law's are clipped by construction); whether a module's command reached the limit
        # (the law saturated) is the entry's "saturated"
        worst("coil_current_unsaturated", entry["peak_coil_current_unsaturated"], coil, "A")
    if problem.limits.superconductor_ramp_rate > 0:
        worst("sc_ramp_rate", entry["peak_sc_ramp_rate"], problem.limits.superconductor_ramp_rate, "A/s")
    if entry.get("min_gap") is not None and nominal_gap is not None:
        worst("smallest_gap", entry["min_gap"], CONTACT * nominal_gap, "m", sense="lower", strict=True)
    return rows


def car_study(problem: Problem, law: VehicleLaw, *, nonlinear: bool = True) -> tuple[dict, list[dict], FlownCar]:
    """The exported law (every module's, :class:`~maglev_opt.model.sampled.VehicleLaw`) on the 12-module car (physics
    mode): (the ``car`` block of controller.json, its limit rows, the car and scenarios it flew, :class:`FlownCar`).

    The physical scenarios of the vehicle stage (:func:`~maglev_opt.vehicle.nonlinear_vehicle_scenarios`): the gust on
    the car, the descent, the lateral gust and the guideway step passing under the car at ``ride.speed`` (module i meets
    it at t_i = (X_front - X_i) / V, generally inside a sample period: the period is split there exactly). On (a) the
    linear sampled-data car: the analog car, zero-order hold on every module's commands, the loop delay in samples;
    (b) the 12 nonlinear magnets K_m I^2 / gap^2 with the same law, held between samples. Anti-windup is shown on the
    nonlinear car on the passing step scaled up until the unsaturated law's module command peaks at
    ANTI_WINDUP_OVERDRIVE times the coil limit.
    """
    from ..vehicle import nonlinear_vehicle_scenarios, sampled_car, scaled_scenario, vehicle_body

    model = loop_model(problem)
    ctrl = problem.section("controller")
    body = vehicle_body(problem, model.plant)
    if law.n_modules != body.geometry.axis_rows.shape[0]:
        raise ValueError(f"the law has {law.n_modules} modules, the car {body.geometry.axis_rows.shape[0]}")
    car = sampled_car(model.structure, list(model.loop_parameters), body, ctrl.sample_rate_hz, ctrl.computation_delay, coil=model.coil)
    scenarios = nonlinear_vehicle_scenarios(problem, body)
    electrical = model.structure.normal_conducting
    plant = model.plant if model.plant.has_nonlinear_model and nonlinear and not electrical else None
    frames = len(body.layout.frames)
    carried = f"{body.n_magnets} magnets" + (f" on {frames} levitation frames" if frames else "")
    linear_model = (f"the analog car of {carried} (coupled rigid body, linearized magnets, each magnet's linearized circuit "
                    "phi' = wc (Ic - dI), anti-aliasing filters), zero-order hold on every magnet's chopper command" if electrical else
                    f"the analog car of {carried} (coupled rigid body, linearized magnets, coil lag, anti-aliasing "
                    "filters), zero-order hold on every magnet's coil and superconducting commands")
    out = {"model": {"linear": linear_model,
                     "nonlinear": f"the same car on its {body.n_magnets} nonlinear magnets K_m (I0 + c + s)^2 / gap^2 (K_m: each "
                                  "magnet's share of the loop's K, in proportion to its nominal force), the discrete law held "
                                  "between samples (exponential trapezoidal rule on the magnets' departure from linear)"},
           "law": "the exported discrete law (the operations of the C step; the C is proven equal to it on the channel loops and "
                  "on the car's passing step, host.car)",
           "delay_model": CAR_DELAY_MODEL, "period": car.period, "hold_lag_samples": car.hold_lag, "delay_split": car.split,
           "peaks_at": "the samples and every breakpoint inside a period (a step's arrival, the delay's split)",
           "scenarios": {}, "units": dict(CAR_UNITS, peak_chopper_command=law.command_units[0])}
    step = scenarios["step_passing"]
    out["step_passing"] = {"arrival_times": [float(t) for t in step.arrival], "speed": problem.section("ride").speed,
                           "height_along_axis": float(step.heights[0]),
                           "arrivals_inside_a_period": int(np.sum(np.abs(step.arrival / car.period - np.round(step.arrival / car.period)) > 1e-9))}
    if plant is None:
        out["nonlinear_skipped"] = ("not requested" if not nonlinear else
                                    "the sampled car's nonlinear magnets are the hybrid's; a normal-conducting magnet's nonlinear "
                                    "circuit (back-EMF, L(z), the chopper's saturation) is flown by the vehicle stage's nonlinear car, "
                                    "with the continuous law" if electrical else
                                    "the problem gives no operating point for the nonlinear magnets (plant.nominal_gap)")
        if electrical:
            del out["model"]["nonlinear"]
    rows: list[dict] = []
    flights = [(name, model_name, sc, p) for name, sc in scenarios.items() for model_name, p in (("linear", None), ("nonlinear", plant))
               if not (model_name == "nonlinear" and p is None)]

    def fly(flight):
        _, _, sc, p = flight
        run = _car_run(car, law, sc, p)
        unsat = _car_run(car, law.linear(), sc, p) if np.any(law.saturated(run.coil_command, run.sc_command)) else None
        return run, unsat

    # The flights are independent (a car, a law and a scenario each): on the cores, in order of the list.
    for (name, model_name, _, p), (run, unsat) in zip(flights, fork_map(fly, flights)):
        entry = _car_entry(car, law, run, unsat)
        out["scenarios"].setdefault(name, {})[model_name] = entry
        rows += _car_limits(problem, model_name, entry, name, None if p is None else float(p.gap))
    if plant is not None:
        small = scaled_scenario(step, CAR_SMALL_SIGNAL_SCALE)
        a, b = _car_run(car, law, small), _car_run(car, law, small, plant)
        agree = {k: float(np.max(np.max(np.abs(getattr(a, k) - getattr(b, k)), axis=0) / np.max(np.abs(getattr(a, k)), axis=0)))
                 for k in ("gap_error", "coil", "sc")}
        from ..vehicle import AGREEMENT_TOLERANCE

        out["small_signal"] = {"scenario": small.name, "measure": "worst module, max |nonlinear - linear| / max |linear| at the samples",
                               **agree, "tolerance": AGREEMENT_TOLERANCE, "agrees": max(agree.values()) <= AGREEMENT_TOLERANCE}
        out["anti_windup"] = car_anti_windup(car, law, step, plant)
    return out, rows, FlownCar(car, scenarios, plant)


def car_anti_windup(car, law: VehicleLaw, step, plant) -> dict:
    """The passing step scaled until the unsaturated law's largest module command is ANTI_WINDUP_OVERDRIVE x the coil
    limit, on the nonlinear car: back-calculation, plain integration and the unsaturated law. Series: the module whose
    unsaturated command peaks highest."""
    lin = _car_run(car, law.linear(), step)
    scenario, scale = saturating_step(step, float(np.max(np.abs(lin.coil_command))), law.coil_limit)
    out = {"plant": f"the car's {law.n_modules} nonlinear magnets, the discrete law in the loop", "runs": {},
           "scenario": dict(anti_windup_scenario(scale, scenario), physical="the guideway step passing under the car at ride.speed",
                            scaled_on="the linear sampled-data car (the nonlinear car's unsaturated command differs by the magnets' curvature)")}
    runs = {"anti_windup": dataclasses.replace(law, anti_windup=True), "no_anti_windup": dataclasses.replace(law, anti_windup=False),
            "unsaturated": law.linear()}
    results = dict(zip(runs, fork_map(lambda one: _car_run(car, one, scenario, plant), list(runs.values()))))  # independent runs
    module = int(np.argmax(np.max(np.abs(results["unsaturated"].coil_command), axis=0)))
    for name, r in results.items():
        g = r.gap_error[:, module]
        sign = np.sign(g[np.argmax(np.abs(g))])
        out["runs"][name] = {"module": module + 1, "peak_gap_error": float(np.max(r.peak_gap_error)),
                             "overshoot": float(max(0.0, -sign * np.min(sign * g))),
                             "peak_sc_current": float(np.max(np.abs(r.sc))), "peak_coil_command": float(np.max(np.abs(r.coil_command))),
                             "final_gap_error": float(g[-1]), "gap_contact_time": r.contact_time, "min_gap": float(np.min(r.min_gap)),
                             "samples_at_or_beyond_limit": int(np.sum(np.any(np.abs(r.coil_command) >= law.coil_limit, axis=1))),
                             "t": r.t.tolist()[::4], "gap_error": g.tolist()[::4], "coil_command": r.coil_command[::4, module].tolist(),
                             "sc_current": r.sc[::4, module].tolist()}
    return out


def car_host_proof(flown: FlownCar, law: VehicleLaw, source_dir: Path, build: Path) -> dict:
    """The compiled double step (of ``law.c_law``, on every module as :meth:`VehicleLaw.on_modules` runs it) flown on
    the car's passing step of :func:`car_study` (``flown``), on the linear sampled-data car and on the nonlinear magnets
    when the study flew them; at every sample the Python law at the inputs the C was given
    (:func:`~maglev_opt.codegen.law_disagreement`): 0 means the C's run is the Python law's, sample for sample (the car's
    verdict is the Python law's: this shows the C is that law on the physical scenario too, in both cars)."""
    library = compile_host(source_dir, "double", build)
    step = flown.scenarios["step_passing"]

    def disagreement(plant=None) -> tuple[dict, int]:
        compiled = recording(c_step(library, "double", law.c_law))
        run = _car_run(flown.car, law, step, plant, step=law.on_modules(compiled))
        return law_disagreement(law.c_law, compiled.calls, np.float64), int(len(run.t) - 1)

    linear, steps = disagreement()
    out = {"scenario": "step_passing", "steps": steps, "double_vs_python": linear["relative_error"],
           "max_relative_error": linear["relative_error"], "oracle_equal": linear["oracle_equal"], "tolerance": HOST_TOLERANCE}
    if flown.plant is not None:
        nonlinear, _ = disagreement(flown.plant)
        out.update(nonlinear_double_vs_python=nonlinear["relative_error"], max_relative_error=max(out["max_relative_error"], nonlinear["relative_error"]),
                   oracle_equal=out["oracle_equal"] and nonlinear["oracle_equal"])
    return out
