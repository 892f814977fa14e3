"""``maglev-opt export``: the design as a digital controller in C, with the host and Cortex-M4 proofs that the C equals it."""

from __future__ import annotations

import math

from ..display import Display, limit_pair, table
from ..errors import DesignFailure, UsageError

# The job is imported in the handler: building the parser (--help) imports no numerics.


def add_parser(sub, add_problem_arguments) -> None:
    p = sub.add_parser("export", help="C code for one controller step at [controller] sample_rate, proven on the host and an emulated Cortex-M4")
    add_problem_arguments(p)
    p.add_argument("--design", default="analytic", metavar="analytic|tuned|FILE.json",
                   help="the continuous design to make digital: the closed form at each channel's plant, the tuner's (every "
                        "channel, with the vehicle modes), or a JSON file with gains Ka, Kv, Ki, Kf (SI; per channel under "
                        "channels.<name>.gains)")
    p.add_argument("--no-sweep", action="store_true", help="skip the sample-rate sweep")
    retune = p.add_mutually_exclusive_group()
    retune.add_argument("--keep-discretized", dest="retune", action="store_const", const="never", default="when_needed",
                        help="keep the continuous design discretized even when it misses a limit on the sampled loop (then exit 1); "
                             "by default the gains are then tuned against the sampled loop (the tuner on the delay-shifted loop, "
                             "its bounds tightened until the exact sampled-loop check meets every limit) and the C is that design")
    retune.add_argument("--retune", dest="retune", action="store_const", const="always",
                        help="tune against the sampled loop even when the discretized design meets every limit (the designs side by side)")
    p.set_defaults(handler=run)


def run(args) -> int:
    from ..jobs.designs import resolve_design
    from ..jobs.export import export_study
    from ..problem import load_problem
    from .main import dumps

    if args.out is None:
        raise UsageError("export needs --out DIR for the generated C; add e.g. --out build/controller")
    problem = load_problem(args.problem, args.overrides)
    result = export_study(problem, resolve_design(problem, args.design), args.out, sweep=not args.no_sweep, retune=args.retune)
    from ..report.export_figures import export_figures

    result.files += [f"figures/{n}" for n in export_figures(args.out / "figures", problem, result)]
    summary = result.to_dict()
    if result.status in ("unstable", "proof_failed", "limits_not_met"):
        if not args.json:
            print(render(problem, result))
        raise DesignFailure(_failure_message(result, Display(problem.display)), summary if args.json else None)
    print(dumps(summary) if args.json else render(problem, result))
    return 0


def _failure_message(result, show: Display) -> str:
    if result.status == "unstable":
        return f"the sampled loop is unstable at {result.sample_rate_hz:g} Hz (spectral radius {result.spectral_radius:.6g}); C written to the --out directory"
    if result.status == "proof_failed":
        return f"the C does not equal the design: host {result.host.get('status')}, target {result.target.get('status')} ({result.host.get('reason') or result.target.get('reason', '')})"
    failed = ", ".join(f"{r['name']} = {v} (bound {b})" for r in result.limits if not r["satisfied"]
                       for v, b in [limit_pair(r["value"], r["bound"], r["unit"], show)])
    lowest = result.sweep.get("lowest_rate_meeting_limits_hz") if result.sweep else None
    return f"at {result.sample_rate_hz:g} Hz the digital loop breaks {failed}" + (f"; the sweep meets every limit from {lowest:g} Hz" if lowest else "")


def _margins_row(r: dict) -> str:
    if not r or "Ms" not in r:  # an unstable sampled loop has no margins (a discretization keeps only its spectral radius)
        return "unstable"
    return (f"Ms {r['Ms']:.4g}, PM {math.degrees(r['phase_margin']):.4g} deg, GM {r['gain_margin_lower']:.3g} to {r['gain_margin_upper']:.3g}, "
            f"DM {1e3 * r['delay_margin']:.4g} ms")


def _gains_text(gains: list) -> str:
    """[Ka, Kv, Ki, Kf], or a modal design's one row per channel in brackets."""
    if gains and isinstance(gains[0], list):
        return "; ".join("[" + ", ".join(f"{g:.5g}" for g in row) + "]" for row in gains)
    return ", ".join(f"{g:.5g}" for g in gains)


def design_table(designs: dict) -> str:
    """Every limit (worst model of the set, SI) for the continuous design, its discretization and the tuned-for-sampling gains."""
    names = list(dict.fromkeys(r["name"] for d in designs.values() for r in d["limits"]))
    labels = list(designs)
    rows = [("gains Ka Kv Ki Kf", " | ".join(_gains_text(designs[k]["gains"]) for k in labels))]
    for name in names:
        cells = []
        for k in labels:
            r = next((r for r in designs[k]["limits"] if r["name"] == name), None)
            cells.append("-" if r is None else f"{r['value']:.5g}{'' if r['satisfied'] else ' NOT MET'}")
        bound = next(r for d in designs.values() for r in d["limits"] if r["name"] == name)
        rows.append((f"{name} ({'<=' if bound['sense'] == 'upper' else '>='} {bound['bound']:.4g} {bound['unit']})", " | ".join(cells)))
    return table(rows, "Designs side by side: " + " | ".join(labels) + " (worst model of the set, SI, no tolerance)")


def _command_text(show, chopper) -> tuple:
    """(the name of the law's first command, its formatter): the hybrid's coil command, a chopper's held command."""
    if chopper is None:
        return "coil command", show.ampere_turns
    if chopper["current_loop"]:
        return "current command", show.ampere_turns
    return "chopper voltage", lambda v: f"{v:.6g} V"


def _second_key(chopper) -> str:
    """The anti-windup demonstration's second series of a chopper's law (jobs.anti_windup.command_keys)."""
    return "peak_integral_command" if chopper["current_loop"] else "peak_current_command"


def _chopper_car_text(show, command, e: dict) -> str:
    """One car run of a normal-conducting magnet's law, worst magnet of each signal (the unsaturated law's: the limits')."""
    return (f"{command[0]} {command[1](max(e['peak_chopper_command']))}"
            + (f", saturated in {e['samples_at_or_beyond_limit']} samples" if e["saturated"] else ", no saturation")
            + f"; gap error {show.length(max(e['peak_gap_error']))}; unsaturated: current swing "
              f"{show.ampere_turns(max(e['peak_current_swing_unsaturated']))}, voltage swing {max(e['peak_voltage_unsaturated']):.4g} V, "
              f"flux density {max(e['peak_flux_density_unsaturated']):.4g} T, current rate "
              f"{show.ampere_turns(max(e['peak_current_rate_unsaturated']))}/s")


def render(problem, result) -> str:
    show = Display(problem.display)
    parts = [f"maglev-opt export: {problem.name}, {result.design} design at {result.sample_rate_hz:g} Hz: {result.status}; "
             f"the C is the {result.exported.replace('_', ' ')} design"]
    rows = [("continuous (the C's gains)", _margins_row(result.continuous))]
    for name, ch in result.channels.items():  # a modal controller: every channel at its own plant
        rows.append((f"{name} channel, continuous | sampled", f"{_margins_row(ch['continuous'])} | {_margins_row(ch['discrete'])}; "
                                                             f"|z|max {ch['spectral_radius']:.6g}"))
    rows += [(name, _margins_row(d) + f"; |z|max {d['spectral_radius']:.6g}") for name, d in result.discretizations.items()]
    parts.append(table(rows, "Margins, nominal plant: the continuous design and its discretizations (loop opened at the controller's error)"
                       + (f"; the unnamed rows are the {'heave' if 'heave' in result.channels else next(iter(result.channels))} channel's"
                          if result.channels else "")))
    if result.designs:
        parts.append(design_table(result.designs))
    chopper = result.law.get("chopper")  # a normal-conducting magnet's
    command = _command_text(show, chopper)
    if result.scenarios:
        parts.append(table([(n, f"peak gap {show.length(p['peak_gap_error'])}; {command[0]} {command[1](p['peak_coil_command'])}"
                                + (f" (unsaturated {command[1](p['peak_coil_command_linear'])})" if "peak_coil_command_linear" in p else "")
                                + (f"; current swing {show.ampere_turns(p['peak_coil_current'])}, voltage swing {p['peak_voltage']:.4g} V, "
                                   f"flux density {p['peak_flux_density']:.4g} T, current rate {show.ampere_turns(p['peak_current_rate'])}/s"
                                   if chopper is not None else ""))
                            for n, p in result.scenarios.items()],
                           "Scenarios on the digital loop, saturation and anti-windup included"))
    if result.car:
        rows = []
        for name, models in result.car["scenarios"].items():
            for model, e in models.items():
                if chopper is not None:
                    rows.append((f"{name}, {model}", _chopper_car_text(show, command, e)))
                    continue
                worst = max(range(len(e["peak_coil_current"])), key=lambda i: e["peak_coil_current"][i])
                rows.append((f"{name}, {model}", f"coil {show.ampere_turns(e['peak_coil_current'][worst])} at module {worst + 1} "
                                                 f"(command {show.ampere_turns(max(e['peak_coil_command']))}"
                                                 + (f", saturated in {e['samples_at_or_beyond_limit']} samples" if e["saturated"] else ", no saturation")
                                                 + f"); gap error {show.length(max(e['peak_gap_error']))}; "
                                                 f"SC ramp {show.ampere_turns(max(e['peak_sc_ramp_rate']))}/s"
                                                 + (f"; smallest gap {show.length(min(e['min_gap']))}" if e.get("min_gap") else "")))
        parts.append(table(rows, "The exported law on the car, worst magnet (per-magnet peaks in controller.json: car; "
                                 f"delay {result.car['delay_model'].split(':')[0]})"))
    if result.anti_windup:
        a = result.anti_windup
        second = "peak SC" if chopper is None else _second_key(chopper).replace("_", " ")
        parts.append(table([(n, f"peak gap {show.length(v['peak_gap_error'])}, overshoot {show.length(v['overshoot'])}, "
                                f"{second} {show.ampere_turns(v['peak_sc_current' if chopper is None else _second_key(chopper)])}, "
                                f"{command[0]} at or beyond its range in {v['samples_at_or_beyond_limit']} samples") for n, v in a["runs"].items()],
                           f"Anti-windup on {a.get('scenario', {}).get('name', 'the step')} (back-calculation), {a['plant']}"))
    h, t = result.host, result.target
    rows = [("host", f"{h.get('status')}: double max relative error {h.get('max_relative_error', math.nan):.3g} (tolerance {h.get('tolerance', math.nan):g}); "
                     f"float {h.get('float_max_relative_error', math.nan):.3g} (bound {h.get('float_bound', math.nan):g})" if "max_relative_error" in h else f"{h.get('status')}: {h.get('reason', '')}")]
    if "car" in h:
        c = h["car"]
        rows.append(("host, on the car", f"double against the Python law on the passing step, {c['steps']} steps: linear car "
                                         f"{c['double_vs_python']:.3g}" + (f", nonlinear car {c['nonlinear_double_vs_python']:.3g}"
                                                                          if "nonlinear_double_vs_python" in c else "")
                     + f" (tolerance {c['tolerance']:g})"))
    if t.get("status") in ("passed", "failed") and "max_ulp" in t:
        rows.append(("Cortex-M4F", f"{t['status']}: {t['steps']} steps under QEMU, max {t['max_ulp']} ULP (bound {t['ulp_bound']}); "
                                   f"step flash {t['flash']} B, static RAM {t['ram']} B, stack {t['stack']} B; {result.flops.get('total')} flops per step"))
    else:
        rows.append(("Cortex-M4F", f"{t.get('status')}: {t.get('reason', '')}"))
    for name, c in result.inter_sample.items():
        rows.append((f"inter-sample ({name})", f"{'passed' if c['within_tolerance'] else 'FAILED'}: {c['substeps']}x finer run equals the discrete "
                                               f"model at the samples to {c['sample_mismatch']:.2g} (tolerance {c['tolerance']:g}); "
                                               f"the gap exceeds its largest sample by {c['gap_excess']:.2g} (relative)"))
    parts.append(table(rows, "Proofs that the C equals the design"))
    if result.sweep:
        sweep = table([(f"{r['sample_rate_hz']:g} Hz", ("every model meets the limits" if r["limits_met"] else "fails " + ", ".join(r["failed"]))
                        + ("; nominal plant meets them" if r["limits_met_nominal"] else "; nominal plant fails " + ", ".join(r["failed_nominal"])))
                       for r in result.sweep["rows"]], "Sample-rate sweep (every limit, worst model of the set; and the nominal plant)")
        for key, who in (("lowest_rate_meeting_limits_hz", "every model"), ("lowest_rate_meeting_limits_nominal_hz", "the nominal plant")):
            rate = result.sweep[key]
            sweep += f"\n  lowest rate from which {who} meets every limit: {rate:g} Hz" if rate else f"\n  no rate of the sweep meets every limit for {who}"
        parts.append(sweep)
    parts += [f"note: {m}" for m in result.messages]
    return "\n\n".join(parts)
