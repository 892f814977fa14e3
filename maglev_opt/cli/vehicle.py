"""``maglev-opt vehicle``: the 12-module vehicle, the nonlinear check and ride quality for a design."""

from __future__ import annotations

from ..errors import DesignFailure, UsageError
from ..problem import load_problem
from ..report.text import Display, table
from ..vehicle import vehicle_study


def add_parser(sub, add_problem_arguments) -> None:
    p = sub.add_parser("vehicle", help="12 canted modules: heave/sway/pitch/yaw, nonlinear validation, ride quality, certificate")
    add_problem_arguments(p)
    p.add_argument("--design", choices=("analytic", "tuned"), default="analytic", help="where the gains come from (default analytic)")
    p.set_defaults(handler=run)


def _gains(problem, design: str):
    if design == "analytic":
        return None
    try:
        from ..design import tuning
    except ImportError:
        raise UsageError("--design tuned needs the tuner (maglev_opt.design.tuning), which is not installed; use --design analytic") from None
    result = tuning.tune(problem)
    if not result.ok or result.gains is None:
        raise DesignFailure(f"the tuner did not return an optimal design ({result.status.value}); nothing to put on the vehicle",
                            result.to_dict())
    return result.gains.vector


def run(args) -> int:
    from .main import dumps, write_summary

    problem = load_problem(args.problem, args.overrides)
    study = vehicle_study(problem, gains=_gains(problem, args.design), design=args.design)
    result = study.to_dict()
    if args.out is not None:
        write_summary(args.out, result, problem)
        study.write_figures(args.out)
    if args.json:
        print(dumps(result))
    else:
        print(render(study, result))
        if args.out is not None:
            print(f"\nwrote {args.out}/summary.json and figures (PNG, SVG)")
    return 0


def render(study, result: dict) -> str:
    show = Display(study.problem.display)
    parts = [f"maglev-opt vehicle: {study.problem.name} ({study.problem.mode} mode, {study.form}, {study.design} gains)",
             table([("states", str(result["states"])), ("spectral abscissa", f"{result['spectral_abscissa']:.6g} rad/s"),
                    ("certificate", f"{result['certificate'].get('status')}"
                                    + (f", decay rate {result['certificate']['decay_rate']:.6g} 1/s" if result["certificate"].get("decay_rate") else ""))],
                   "Closed loop")]
    rows = []
    for name, motion in result["motions"].items():
        text = "; ".join(f"{k} {show.length(v['peak']) if k in ('y', 'z') else format(v['peak'] * 57.29577951308232, '.4g') + ' deg'} at {v['time']:.3g} s"
                         for k, v in motion.items())
        rows.append((name, text))
    if rows:
        parts.append(table(rows, "Body motion (peak |value|)"))
    if result["lift"]:
        parts.append(table([("heave per unit gap shift", f"{result['lift']['heave_per_gap']:.6g} (1/cos cant = {result['lift']['expected_heave_per_gap']:.6g})"),
                            ("sway per unit gap shift", f"{result['lift']['sway_per_gap']:.3g}")], "Left and right in unison"))
    nl = [(name, f"min gap {show.length(r['min_gap'])}, peak coil {show.ampere_turns(r['peak_coil_current'])}, "
                 f"{'saturated' if r['saturated'] else 'not saturated'}, {'PASS' if r['passed'] else 'FAIL'}"
                 + (f" ({r['failure']})" if r.get("failure") else "")
                 if r.get("min_gap") is not None else f"FAIL ({r['failure']})")
          for name, r in result["nonlinear"].items()]
    if nl:
        parts.append(table(nl, "Module on the nonlinear magnet"))
    ride = result["ride"]["module"]
    e, mc = ride["exact"], ride["monte_carlo"] or {}
    parts.append(table([("RMS gap error", f"{show.length(e['rms_gap_error'])} (Monte Carlo {show.length(mc.get('rms_gap_error', float('nan')))})"),
                        ("RMS coil current", f"{show.ampere_turns(e['rms_coil_current'])} (Monte Carlo {show.ampere_turns(mc.get('rms_coil_current', float('nan')))})"),
                        ("RMS acceleration", f"{e['rms_acceleration']:.4g} m/s^2 (Monte Carlo {mc.get('rms_acceleration', float('nan')):.4g})"),
                        ("Wk-weighted RMS", f"{e['weighted_rms_acceleration']:.4g} m/s^2: {ride['comfort']['reaction']} (ISO 2631-1)")],
                       f"Ride quality at {ride['speed'] * 3.6:.4g} km/h (module)"))
    return "\n\n".join(parts)
