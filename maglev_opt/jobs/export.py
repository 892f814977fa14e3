"""The export job: a controller made digital at ``controller.sample_rate``, its C step, and the proofs that the C equals it.

One path for every controller (a list of channels, :func:`~maglev_opt.jobs.designs.resolve_design`):

1. each channel's sampled-data loop (exact ZOH of the analog side) with its integrator by Tustin pre-warped at
   the channel's continuous crossover; discrete eigenvalues, margins and every limit at every model of its set
   (:mod:`maglev_opt.design.digital_controller`, :mod:`maglev_opt.design.sampled_check`);
2. when the discretized design misses a limit there, the gains tuned against the sampled loop
   (:mod:`maglev_opt.design.sampled_tuning`); the C is the design that holds;
3. C for one controller step from CasADi, in double and float, compiled with -Wall -Wextra -Werror; what the
   step is follows from the law's rows (:attr:`~maglev_opt.model.sampled.VehicleLaw.module_law`): the module law
   flashed on every module, or one central step on every module's sensors (:mod:`maglev_opt.codegen`);
4. host proof: the compiled step in closed loop against the Python discrete plant, every scenario; target proof:
   the float step under QEMU on a Cortex-M4F, word for word;
5. the law on the 12-module car (:mod:`.export_car`), anti-windup (:mod:`.anti_windup`), the sample-rate sweep.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..analysis.responses import worksheet_scenarios
from ..analysis.robustness import ROBUSTNESS_UNITS
from ..analysis.sampled import inter_sample, simulate_sampled
from ..codegen import HOST_TOLERANCE, flop_count, generate_step, host_proof, step_usage, target_proof
from ..design.digital import discretizations
from ..design.digital_controller import DigitalController, digital_controller
from ..design.sampled_check import SWEEP_RATES_HZ, continuous_check, sample_rate_sweep
from ..design.sampled_tuning import sampled_tuning_design, tune_for_sampling
from ..model.loop_model import loop_model
from ..model.sampled import held_command_names
from ..parallel import fork_map
from ..problem import Problem
from ..results import channel_row, finite
from ..vehicle import Controller
from .anti_windup import loop_anti_windup
from .export_car import car_host_proof, car_study

__all__ = ["EXPORT_UNITS", "INTER_SAMPLE_TOLERANCE", "RETUNE", "ExportResult", "export_study", "exported_design"]

#: The inter-sample check's stated tolerance: the fine re-simulation at the samples equals the discrete model to this.
INTER_SAMPLE_TOLERANCE = 1e-9
#: When :func:`export_study` tunes the gains against the sampled loop: always (the report's designs side by side), when
#: the discretized design misses a limit there (the default), or never (the discretized design is the C, as it is).
RETUNE = ("always", "when_needed", "never")

EXPORT_UNITS = {
    "gains": {"Ka": "s^2", "Kv": "s", "Ki": "1/s", "Kf": "A/m"}, "sample_rate_hz": "Hz", "period": "s",
    "continuous": ROBUSTNESS_UNITS, "discrete": ROBUSTNESS_UNITS, "discretizations": ROBUSTNESS_UNITS,
    "eigenvalues": "1 (z-plane)", "spectral_radius": "1",
    "scenarios": {"peak_gap_error": "m", "peak_coil_command": "A", "peak_coil_current": "A",
                  "peak_sc_current": "A", "peak_coil_command_linear": "A", "peak_coil_current_linear": "A",
                  "peak_current_command": "A", "peak_integral_command": "A", "peak_voltage": "V", "peak_voltage_linear": "V", "peak_flux_density": "T",
                  "peak_flux_density_linear": "T", "peak_current_rate": "A/s", "peak_current_rate_linear": "A/s"},
    "limits": "each row's own unit", "designs": "gains as gains; limits in each row's own unit",
    "inter_sample": {"peak_gap_samples": "m", "peak_gap_fine": "m", "peak_coil_samples": "A", "peak_coil_fine": "A",
                     "sample_mismatch": "1", "gap_excess": "1", "tolerance": "1"},
    "anti_windup": {"peak_gap_error": "m", "overshoot": "m", "peak_sc_current": "A", "peak_coil_command": "A",
                    "final_gap_error": "m", "t": "s", "gap_error": "m", "coil_command": "A", "sc_current": "A",
                    "peak_current_command": "A", "peak_integral_command": "A", "peak_voltage_command": "V", "current_command": "A",
                    "integral_command": "A", "voltage_command": "V"},
    "sweep": {"sample_rate_hz": "Hz", "Ms": "1", "phase_margin": "rad", "delay_margin": "s", "gain_margin_upper": "1",
              "gain_margin_lower": "1", "peak_coil_step": "A", "spectral_radius": "1"},
    "host": {"max_relative_error": "1", "float_max_relative_error": "1", "static_checks": {"step_stack_bytes": "bytes"}},
    "target": {"flash": "bytes", "ram": "bytes", "stack": "bytes", "max_ulp": "ULP", "sizes": "bytes"},
    "law": {"Ka": "s^2", "Kv": "s", "Ki": "1/s", "Kf": "A/m", "increment": "1 (x3 per m of error)",
            "feedthrough": "1", "coil_limit": "A",
            "chopper": {"resistance": "V/A (R / N, per ampere-turn)", "current_low": "A", "current_high": "A", "voltage_low": "V",
                        "voltage_high": "V"}},
    "analog": "SI of the analog states (m, m/s, A, m/s^2) and commands (A; a voltage-driven chopper's: V)", "closed_loop": "SI, per sample",
    "car": "its own map: car.units", "diagnostics": {"peak_gap_error": "m", "peak_coil_command": "A",
                                                         "peak_coil_command_unsaturated": "A",
                                                         "peak_channel_sc_current": "A", "peak_channel_voltage": "V"},
}


def export_units(law: dict) -> dict:
    """:data:`EXPORT_UNITS` for an exported law (``ExportResult.law``): the first command's peaks are volts on a
    voltage-driven chopper (its held command is the voltage), ampere-turns otherwise."""
    if (law.get("chopper") or {}).get("current_loop") is not False:
        return EXPORT_UNITS
    units = {k: dict(v) if isinstance(v, dict) else v for k, v in EXPORT_UNITS.items()}
    for block, keys in (("scenarios", ("peak_coil_command", "peak_coil_command_linear")),
                        ("diagnostics", ("peak_coil_command", "peak_coil_command_unsaturated"))):
        units[block].update(dict.fromkeys(keys, "V"))
    return units


@dataclass
class ExportResult:
    """Everything the export computed; ``to_dict`` is controller.json's summary and the report's source.

    Figures of one channel (``continuous``, ``discrete``, ``discretizations``) are the lead channel's (heave, or the
    one channel); ``gains`` is that channel's [Ka, Kv, Ki, Kf] for a controller of one channel, else one row per
    channel; limits, eigenvalues and the spectral radius cover every channel.
    """

    problem: str
    design: str
    gains: list
    sample_rate_hz: float
    computation_delay: int
    precision: str
    law: dict
    continuous: dict
    discrete: dict
    discretizations: dict
    eigenvalues: list
    spectral_radius: float
    scenarios: dict
    inter_sample: dict
    limits: list
    anti_windup: dict
    sweep: dict
    flops: dict  # floating-point operations per step, by kind
    designs: dict  # continuous, discretized and tuned-for-sampling side by side: gains and limits
    messages: list
    host: dict = field(default_factory=dict)  # filled by the proofs, after the C is written
    target: dict = field(default_factory=dict)
    files: list = field(default_factory=list)
    structure: str = "decentralized"  # controller.structure (a label: the data is ``channels`` and the law's rows)
    channels: dict = field(default_factory=dict)  # several channels: each one's row, plant, gains, margins, eigenvalues, limits, law
    exported: str = "discretized"  # which design of ``designs`` the C is: see :func:`exported_design`
    # The exported law on the 12-module car (physics mode): per-module peaks, linear and nonlinear; its limit rows are in
    # ``limits`` (named "car (...)"), so the verdict includes them.
    car: dict = field(default_factory=dict)
    # Runs that are no proof and no part of the verdict (a central law's step on all channel coordinates at once).
    diagnostics: dict = field(default_factory=dict)

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0

    @property
    def limits_met(self) -> bool:
        return all(row["satisfied"] for row in self.limits)

    @property
    def proofs_passed(self) -> bool:
        inter = all(c["within_tolerance"] for c in self.inter_sample.values())
        return inter and self.host.get("status") == "passed" and self.target.get("status") in ("passed", "skipped")

    @property
    def status(self) -> str:
        if not self.stable:
            return "unstable"
        if not self.proofs_passed:
            return "proof_failed"
        return "ok" if self.limits_met else "limits_not_met"

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["status"] = self.status
        d["stable"] = self.stable
        d["units"] = export_units(self.law)
        return d


def exported_design(designs: dict) -> tuple[str, str]:
    """(which design the C is, why): the discretized continuous design, unless it misses a limit on the sampled loop
    and the design tuned for sampling meets every one, exactly (then that one: the C to flash is the one that holds)."""
    missed = [r["name"] for r in designs["discretized"]["limits"] if not r["satisfied"]]
    tuned = designs.get("tuned_for_sampling")
    if not missed:
        return "discretized", "the C is the continuous design discretized: it meets every limit on the sampled loop"
    if tuned is not None and tuned.get("verified"):
        return "tuned_for_sampling", (f"the C is the design tuned for sampling: the discretized design misses {', '.join(missed)} on "
                                      "the sampled loop, the tuned one meets every limit there")
    return "discretized", (f"the C is the continuous design discretized, which misses {', '.join(missed)} on the sampled loop"
                           + ("; no design tuned for sampling meets every limit" if tuned is not None else "; not tuned for sampling"
                              " (kept as discretized: --keep-discretized, retune=\"never\")"))


def export_study(problem: Problem, controller: Controller, out_dir: Path, *, proofs: bool = True, sweep: bool = True,
                 sweep_rates: tuple[float, ...] = SWEEP_RATES_HZ, retune: str = "when_needed", car: bool = True) -> ExportResult:
    """Make ``controller`` digital, write its C, prove the C against the design; everything goes to ``out_dir``.

    Parameters
    ----------
    problem
        The problem; ``[controller]`` gives the sample rate, computation delay, precision and anti-windup.
    controller
        The continuous design, one [Ka, Kv, Ki, Kf] per channel (:func:`~maglev_opt.jobs.designs.resolve_design`);
        its ``design`` is the label of the export.
    out_dir
        Where the C (the problem's precision at the top, both under ``c/``), controller.json and the README go.
    proofs
        Compile and run the host and Cortex-M4F proofs.
    sweep, sweep_rates
        The sample-rate sweep of the discretized continuous design, at these rates [Hz].
    retune
        One of :data:`RETUNE`: tune the gains against the sampled loop ``"always"``, ``"when_needed"`` (the
        discretized design misses a sampled limit) or ``"never"``; the C is the tuned design when the discretized
        one misses a limit and the tuned one meets every one (:func:`exported_design`).
    car
        In physics mode, also fly the exported law on the 12-module car, linear and nonlinear (:func:`~.export_car.car_study`);
        its per-module limits join the verdict.

    Returns
    -------
    ExportResult
        ``status`` is ok, limits_not_met, proof_failed or unstable; controller.json is its ``to_dict``.
    """
    if retune not in RETUNE:
        raise ValueError(f"retune must be one of {', '.join(RETUNE)}, not {retune!r}")
    if controller.gains is None:
        raise ValueError("export needs a controller with gains (maglev_opt.jobs.designs.resolve_design)")
    ctrl = problem.section("controller")
    fs = ctrl.sample_rate_hz
    names = list(controller.names)
    several = len(names) > 1  # the JSON names rows and blocks by channel only when there are several
    discretized = digital_controller(problem, controller, fs)
    messages = [_sampling_message(problem)]
    if problem.mode == "worksheet":
        messages.append("worksheet mode: the sampled loop uses the physical gust Fd (slip 1 belongs to the continuous algebraic loop)")
    if several:
        messages.append(f"{controller.structure} controller: {len(names)} channels ({', '.join(names)}), each sampled at its own plant; "
                        f"the top-level margins are the {names[controller.lead]} channel's, the limits every channel's")
    designs = {"continuous": {"gains": _per_channel(names, [d.gains for d in discretized.loops]), "loop": "continuous",
                              "limits": _named(names, [continuous_check(problem, d.gains, ch.mode) for ch, d in zip(controller.channels, discretized.loops)])},
               "discretized": {"gains": _per_channel(names, [d.gains for d in discretized.loops]), "loop": f"sampled at {fs:g} Hz, Tustin pre-warped",
                               "limits": _named(names, [d.limits for d in discretized.loops])}}
    missed = not all(r["satisfied"] for r in designs["discretized"]["limits"])
    if retune == "always" or (retune == "when_needed" and missed):
        tunings = tune_for_sampling(problem, controller, fs)
        if tunings is None:
            messages.append("worksheet mode: the tuner's loop is ideal, it cannot carry the hold's delay; not tuned for sampling")
        else:
            entry, note = sampled_tuning_design(problem, tunings, fs, names if several else None)
            messages.append(note)
            if entry is not None:
                designs["tuned_for_sampling"] = entry
    exported, why = exported_design(designs)
    messages.append(why)
    digital = discretized
    if exported == "tuned_for_sampling":
        tuned = designs[exported]["gains"]
        digital = digital_controller(problem, controller, fs, gains=tuned if several else [tuned])
    rho = digital.spectral_radius
    scenarios = worksheet_scenarios(problem)
    peaks, checks, diagnostics = _scenario_runs(digital, scenarios) if rho < 1 else ({}, {}, {})
    car_block, car_rows, flown = car_study(problem, digital.law) if rho < 1 and car and problem.mode != "worksheet" else ({}, [], None)
    lead = digital.loops[controller.lead]
    result = ExportResult(
        problem=problem.name, design=controller.design, gains=_per_channel(names, [d.gains for d in digital.loops]), sample_rate_hz=fs,
        computation_delay=ctrl.computation_delay, precision=ctrl.precision, law=digital.c_law.to_dict(), continuous=lead.continuous,
        discrete=lead.discrete, discretizations=discretizations(problem, lead.loop, lead.gains, lead.law),
        eigenvalues=sorted((e for d in digital.loops for e in d.eigenvalues), key=lambda e: -e["abs"]), spectral_radius=rho,
        scenarios=peaks, inter_sample=checks, limits=_named(names, [d.limits for d in digital.loops]) + car_rows, car=car_block,
        diagnostics=diagnostics, anti_windup=car_block.get("anti_windup") or (loop_anti_windup(digital, scenarios["step"]) if rho < 1 else {}),
        # the sweep is of the continuous design discretized at each rate: the rate it needs without retuning
        sweep=sample_rate_sweep(problem, discretized, sweep_rates) if sweep else {}, messages=messages,
        flops=flop_count(digital.c_law), designs=designs, structure=controller.structure, exported=exported,
        channels={ch.name: {"channel": ch.to_dict(), "gains": d.gains, "continuous": d.continuous, "discrete": d.discrete,
                            "spectral_radius": d.spectral_radius, "eigenvalues": d.eigenvalues, "limits": d.limits,
                            "law": d.law.to_dict()} for ch, d in zip(controller.channels, digital.loops)} if several else {})
    _write_and_prove(problem, result, digital, scenarios, out_dir, proofs, car=flown)
    return result


def _per_channel(names: list[str], values: list):
    """A value per channel as the JSON gives it: the one channel's own for a controller of one channel, else the list."""
    return values if len(names) > 1 else values[0]


def _named(names: list[str], rows: list[list[dict]]) -> list[dict]:
    """Every channel's limit rows, named "<channel>: <limit>" when there are several channels."""
    if len(names) == 1:
        return list(rows[0])
    return [channel_row(r, n) for n, channel_rows in zip(names, rows) for r in channel_rows]


def _sampling_message(problem: Problem) -> str:
    ctrl = problem.section("controller")
    model = loop_model(problem)
    text = f"sampled-data loop at {ctrl.sample_rate_hz:g} Hz, computation delay {ctrl.computation_delay} sample(s)"
    if model.structure.pade_order:
        text += f"; the [loop] delay {model.loop_parameters[2] * 1e3:g} ms is an exact transport delay between the hold and the coil"
    return text


def _scenario_runs(digital: DigitalController, scenarios: dict) -> tuple[dict, dict, dict]:
    """(scenarios, inter_sample, diagnostics) of the exported law on the loops its C closes.

    The module law closes the module loop: the problem's scenarios on it are physical, their peaks are the export's
    ``scenarios``, and the step and gust runs are re-simulated between the samples. A central law closes the channel
    loops side by side: the problem's scenarios on every channel coordinate at once are no physical load (the physical
    ones are the car's), so their module peaks are a named diagnostic, and each channel's own loop is re-simulated
    between the samples on the step.
    """
    if digital.local:
        loop, law = digital.plant, digital.c_law
        peaks, responses = {}, {}
        for name, sc in scenarios.items():
            responses[name] = simulate_sampled(loop, law, sc)
            peaks[name] = _scenario_peaks(responses[name], simulate_sampled(loop, law.linear(), sc), law)
        return peaks, {name: _inter_sample_check(loop, responses[name]) for name in ("step", "gust") if name in responses}, {}
    # Every scenario and every channel's step independent of the others: on the cores (fork_map keeps their order).
    diagnostic = dict(zip(scenarios, fork_map(lambda sc: _all_modules_peaks(digital, sc), list(scenarios.values()))))
    checks = dict(zip((f"{ch.name}, step" for ch in digital.channels),
                      fork_map(lambda d: _inter_sample_check(d.loop, simulate_sampled(d.loop, d.law, scenarios["step"])), list(digital.loops))))
    return {}, checks, {"all_channels_at_once": {
        "name": "diagnostic: all channels at once",
        "why": "the problem's scenarios on every channel coordinate at once (the rails get W^T (h, h, h, h), which no guideway "
               "produces): a check of the channel loops side by side and the input of the C's host and target proofs, no proof "
               "of the design and not in the verdict; the physical scenarios are the car's (car)",
        "scenarios": diagnostic}}


def _scenario_peaks(response, linear, law) -> dict:
    """Peaks of one scenario on the module loop, the law saturating (``response``) and unsaturated (``linear``); a
    normal-conducting magnet's "coil command" is its chopper's held command, its second command is named as the law
    names it, and its voltage, flux density and current rate are the loop's (at the samples and just after every new
    command)."""
    out = {"peak_gap_error": response.peak("gap_error")[1], "peak_coil_current": response.peak("coil_ampere_turns")[1],
           "peak_coil_command": float(np.max(np.abs(response.commands[:, 0]))),
           "peak_coil_command_linear": float(np.max(np.abs(linear.commands[:, 0]))),
           "peak_coil_current_linear": linear.peak("coil_ampere_turns")[1]}
    if "voltage" in response.names:
        out[f"peak_{law.command_names[1]}"] = float(np.max(np.abs(response.second)))
        for name in ("voltage", "flux_density", "current_rate"):
            out[f"peak_{name}"], out[f"peak_{name}_linear"] = response.peak(name)[1], linear.peak(name)[1]
    else:
        out["peak_sc_current"] = response.peak("sc_ampere_turns")[1]
    return out


def _all_modules_peaks(digital: DigitalController, scenario) -> dict:
    """Module peaks of the central law on the channel loops: gap errors W^T (channel gaps), exact on the rigid body; the
    modules' coil commands (after saturation) and unsaturated; the channels' superconducting ampere-turns."""
    law = digital.c_law
    run = digital.run(law, scenario)
    unsaturated = digital.run(law.linear(), scenario).coil_command
    per = len(run.response.names)
    out = {"peak_gap_error": float(np.max(np.abs(run.gap_error))), "peak_coil_command": float(np.max(np.abs(run.coil_command))),
           "peak_coil_command_unsaturated": float(np.max(np.abs(unsaturated))),
           "samples_at_or_beyond_limit": int(np.sum(np.any(law.saturated(run.coil_command, run.sc), axis=1)))}
    if law.chopper is None:
        out["peak_channel_sc_current"] = float(np.max(np.abs(run.response.y[:, 2::per])))
    else:
        column = run.response.names.index("voltage")  # at the samples and just after every new command
        out["peak_channel_voltage"] = float(max(np.max(np.abs(run.response.y[:, column::per])), np.max(np.abs(run.response.right[:, column::per]))))
    return out


def _inter_sample_check(loop, response) -> dict:
    check = inter_sample(loop, response).to_dict()
    check["tolerance"] = INTER_SAMPLE_TOLERANCE
    check["within_tolerance"] = check["sample_mismatch"] <= INTER_SAMPLE_TOLERANCE
    return check


def _loop_matrices(loop, law) -> dict:
    """controller.json's matrices of one sampled loop: the analog side, the closed loop and the loop gain (SI)."""
    closed = loop.closed_loop(law)
    gain = loop.loop_gain(law)
    return {
        "analog": {"states": list(loop.state_names), "inputs": [*held_command_names(loop.model.structure), "Fd", "g"],
                   "A": loop.A.tolist(), "B": loop.B.tolist(), "Phi": loop.Phi.tolist(),
                   "Gamma_late": loop.Gamma_late.tolist(), "Gamma_early": loop.Gamma_early.tolist(),
                   "hold_lag_samples": loop.hold_lag, "delay_split": loop.split},
        "closed_loop": {"states": list(closed.state_names), "A": closed.A.tolist(), "B": closed.B.tolist(),
                        "C": closed.C.tolist(), "D": closed.D.tolist()},
        "loop_gain": {"A": gain.A.tolist(), "B": gain.B.tolist(), "C": gain.C.tolist(), "D": gain.D.tolist()},
    }


def _matrices(digital: DigitalController) -> dict:
    """controller.json's matrices: the module loop's for the module law; the rows and every channel loop's otherwise."""
    if digital.local:
        return _loop_matrices(digital.plant, digital.c_law)
    return {"rows": digital.law.rows.tolist(),
            "channel_loops": {ch.name: _loop_matrices(d.loop, d.law) for ch, d in zip(digital.channels, digital.loops)}}


def _write_and_prove(problem: Problem, result: ExportResult, digital: DigitalController, scenarios: dict, out_dir: Path, proofs: bool,
                     car=None) -> None:
    """Write the C (the problem's precision at the top, both under c/), prove it, write controller.json and the README."""
    ctrl = problem.section("controller")
    law, plant = digital.c_law, digital.plant
    # Absolute: the compilers run in their own build directory, where a relative --out would point nowhere.
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    source_dir = out_dir / "c"
    files = generate_step(law, out_dir, ctrl.precision)
    for precision in ("double", "float"):
        files += generate_step(law, source_dir / precision, precision)
    result.files = [str(f.relative_to(out_dir)) for f in files]
    if proofs and result.stable:
        with tempfile.TemporaryDirectory(prefix="maglev-export-") as tmp:
            build = Path(tmp)
            try:
                result.host = host_proof(plant, law, scenarios, source_dir, build)
                if car is not None and result.host.get("status") == "passed":
                    result.host["car"] = car_host_proof(car, digital.law, source_dir, build)
                    if result.host["car"]["max_relative_error"] > HOST_TOLERANCE or not result.host["car"]["oracle_equal"]:
                        result.host["status"] = "failed"
            except (RuntimeError, OSError) as exc:
                result.host = {"status": "failed", "reason": str(exc)}
            result.target = target_proof(plant, law, scenarios["step"], source_dir, build)
    elif not proofs:
        result.host = {"status": "skipped", "reason": "proofs not requested"}
        result.target = {"status": "skipped", "reason": "proofs not requested"}
    data = {**result.to_dict(), "period": plant.period, **_matrices(digital)}
    (out_dir / "controller.json").write_text(json.dumps(finite(data), indent=2) + "\n")
    which = result.design + (" design, tuned for sampling" if result.exported == "tuned_for_sampling" else " design")
    (out_dir / "README.md").write_text(f"# Controller step for {problem.name} ({which}, {result.sample_rate_hz:g} Hz)\n\n"
                                       + step_usage(ctrl.precision, law))
