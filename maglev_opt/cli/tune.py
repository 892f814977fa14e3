"""``maglev-opt tune``: the NLP design, checked independently, side by side with the closed form."""

from __future__ import annotations

import math

from ..design.tuning import Tuner
from ..errors import DesignFailure
from ..jobs.analytic import analytic_study, units_map
from ..problem import load_problem
from ..report.text import Display, table


def add_parser(sub, add_problem_arguments) -> None:
    p = sub.add_parser("tune", help="optimal gains under gap, coil-current and robustness limits (CasADi + IPOPT)")
    add_problem_arguments(p)
    p.set_defaults(handler=run)


def run(args) -> int:
    from .main import dumps, write_summary

    problem = load_problem(args.problem, args.overrides)
    analytic = analytic_study(problem).to_dict()
    tuner = Tuner(problem)
    result = tuner.solve()
    out = dict(analytic)
    out.update(result.to_dict())
    out["analytic"] = analytic["gains"]
    out["mode"] = problem.mode
    out["closed_form_mode"] = tuner.closed_form
    out["units"] = dict(units_map(), constraints="SI of each limit (m, A, rad, s, 1)", objective="SI of the objective")
    if result.gains is not None:
        out["gains"] = result.gains.to_dict(analytic["gains"]["omega_ol"])
    if not result.ok:
        raise DesignFailure(f"tuning {result.status.value}: " + "; ".join(
            f"{c['name']} = {c['value']:.4g} (bound {c['bound']:.4g})" for c in result.violated) or result.solver.get("return_status", ""), out)
    if args.out is not None:
        write_summary(args.out, out, problem)
    if args.json:
        print(dumps(out))
    else:
        show = Display(problem.display)
        g, a = result.gains, analytic["gains"]
        rows = [(k, f"{getattr(g, k):.6g}   (closed form {a[k]:.6g})") for k in ("Ka", "Kv", "Ki")]
        rows.append(("Kf", f"{show.kf(g.Kf)}   (closed form {show.kf(a['Kf'])})"))
        print(f"maglev-opt tune: {problem.name} ({problem.mode} mode): {result.status.value}")
        print(table(rows, "Gains"))
        lines = [(c["name"], f"{c['value']:.5g} vs bound {c['bound']:.5g}" + ("  [active]" if c["active"] else "")) for c in result.constraints]
        print(table(lines, "Limits (independent check, worst model, SI)"))
        if result.robustness:
            r = result.robustness
            print(table([("Ms", f"{r['Ms']:.4g}"), ("phase margin", f"{math.degrees(r['phase_margin']):.3g} deg"),
                         ("delay margin", f"{1e3 * r['delay_margin']:.3g} ms")], "Robustness (worst model)"))
    return 0
