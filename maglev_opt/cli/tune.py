"""``maglev-opt tune``: the NLP design, checked independently, side by side with the closed form."""

from __future__ import annotations

import math

from ..display import Display, limit_value, table
from ..errors import DesignFailure

# The job (CasADi, SLSQP) is imported in the handler: building the parser (--help) imports no numerics.


def add_parser(sub, add_problem_arguments) -> None:
    p = sub.add_parser("tune", help="optimal gains under gap, coil-current and robustness limits (CasADi + SLSQP on the peaks)")
    add_problem_arguments(p)
    p.set_defaults(handler=run)


def run(args) -> int:
    from ..jobs.tune import tune_study, violations
    from .main import dumps, load_study_problem, write_outputs

    problem = load_study_problem(args)
    study = tune_study(problem)
    result, out = study.result, study.to_dict()
    if args.out is not None:
        # The figures are the lead channel's loop: the module loop, or heave (the loop the gust and the uniform guideway reach).
        shown = result.results[result.controller.lead]
        write_outputs(args.out, out, problem, lambda d: write_figures(d, problem, study.tuner, shown, study.analytic))
    if not args.json:
        # A failing tune prints the same report: its least-violating design and the limits that fight, in display units.
        print(study_report(problem, study))
    elif result.ok:
        print(dumps(out))
    if not result.ok:
        raise DesignFailure(f"tuning {result.status.value}: " + (violations(result) or result.solver.get("return_status", "")), out)
    return 0


def study_report(problem, study) -> str:
    """Every channel's :func:`text_report` (one for a single loop)."""
    result = study.result
    if len(result.channels) == 1:
        return text_report(problem, result.results[0], study.analytic, study.analytic_check)
    parts = [f"maglev-opt tune: {problem.name}: {result.controller.structure} controller, {result.status.value}"]
    for channel, r in zip(result.channels, result.results):
        closed = {"gains": study.channel_closed_forms[channel.name].to_dict()}  # the closed form at the channel's plant
        parts.append(f"\nchannel {channel.name} (mass factor {channel.mode.mass_factor:.4g}):\n"
                     + text_report(problem, r, closed, study.channel_checks[channel.name]))
    return "\n".join(parts)


def text_report(problem, result, analytic: dict, analytic_check: list | None) -> str:
    """The tuned gains, every limit (tuned and closed form, from the Limit objects) and the solver, in display units.
    A tune without a verified design shows its least-violating one, and names the limits that fight."""
    show = Display(problem.display)
    g, a = result.gains, analytic["gains"]
    lines = [f"maglev-opt tune: {problem.name} ({problem.mode} mode): {result.status.value}"]
    if g is None:
        return "\n".join(lines + [f"note: {m}" for m in result.messages])
    least = result.solver.get("least_violation")
    if least is not None:
        lines.append(f"no design meets every limit; the least-violating one (largest normalized violation "
                     f"{least['least_max_normalized_violation']:.3g}), and the limits that fight there: "
                     + ", ".join(least["binding_limits"]))
    rows = [("Ka", f"{g.Ka:.6g} s^2   (closed form {a['Ka']:.6g} s^2)"), ("Kv", f"{g.Kv:.6g} s   (closed form {a['Kv']:.6g} s)"),
            ("Ki", f"{g.Ki:.6g} 1/s   (closed form {a['Ki']:.6g} 1/s)"), ("Kf", f"{show.kf(g.Kf)}   (closed form {show.kf(a['Kf'])})")]
    if g.omega_z is not None:
        rows.append(("wz", f"{g.omega_z:.6g} rad/s   (closed form {a['omega_z']:.6g} rad/s)"))
    lines.append(table(rows, "Gains" if result.ok else "Gains (not a verified design)"))
    closed = {c.key: c for c in (analytic_check or [])}
    limit_rows = []
    for c in result.constraints:
        text = f"{limit_value(c.value, c.unit, show)} vs bound {limit_value(c.bound, c.unit, show)}"
        if c.margin_to_bound is not None:
            # Signed, so a limit 1e-5 past its bound shows as past it whatever the rounding of the values.
            text += f"  margin {100 * c.margin_to_bound:+.3g} %"
        text += "  [active]" if c.active else ""
        text += "" if c.satisfied else "  VIOLATED"
        if c.key in closed:
            cf = closed[c.key]
            text += f";  closed form {limit_value(cf.value, cf.unit, show)}" + ("" if cf.satisfied else " BREAKS IT")
        limit_rows.append((c.name, text))
    lines.append(table(limit_rows, "Limits (independent check, worst model of the set)"))
    if result.robustness:
        r = result.robustness
        lines.append(table([("Ms", f"{r['Ms']:.6g}"), ("phase margin", f"{math.degrees(r['phase_margin']):.5g} deg"),
                            ("delay margin", f"{1e3 * r['delay_margin']:.5g} ms"),
                            ("gain margins", f"{r['gain_margin_lower']:.5g} to {r['gain_margin_upper']:.5g}"),
                            ("delay model", "exact e^{-sT}" if r.get("delay") else "no delay")], "Robustness (worst model)"))
    s = result.solver
    if "rounds" in s:
        rows = [("SLSQP", f"{s['return_status']}, {s['iterations']} iterations in {s['rounds']} round(s) of rows, "
                          f"{s.get('wall_time_s', s['solve_time_s']):.3g} s in all")]
        ms = s.get("multistart")
        if ms:
            rows.append(("multistart", f"{ms['starts']} starts from a screen of {ms['screen']['screened']} designs; "
                                       f"{ms['reached_best']} reached the best, {ms['distinct_optima']} distinct optim"
                                       f"{'um' if ms['distinct_optima'] == 1 else 'a'}"))
        lines.append(table(rows, "Solver"))
    lines += [f"note: {m}" for m in result.messages]
    return "\n".join(lines)


def write_figures(out_dir, problem, tuner, result, analytic) -> list[str]:
    """Tuned against analytic responses, and Bode and Nyquist plots with the margins and the Ms circle."""
    from ..report.design_figures import comparison_figures

    if result.gains is None or tuner.closed_form:
        return []
    return comparison_figures(out_dir, problem, tuner.model, {"analytic": [analytic["gains"][k] for k in ("Ka", "Kv", "Ki", "Kf")],
                                                              "tuned": list(result.gains.vector)})
