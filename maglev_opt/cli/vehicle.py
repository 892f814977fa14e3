"""``maglev-opt vehicle``: the problem's car (its magnets, frames and body), the nonlinear check and ride quality for a design."""

from __future__ import annotations

import sys

from ..display import Display, table
from ..errors import DesignFailure

# The job and its figures are imported where they are used: building the parser (--help) imports no numerics.


def add_parser(sub, add_problem_arguments) -> None:
    p = sub.add_parser("vehicle", help="the car (every magnet, its frames and body): stability, certificate, limits at every magnet, "
                       "the nonlinear car, ride quality")
    add_problem_arguments(p)
    p.add_argument("--design", default="analytic", metavar="analytic|tuned|FILE.json",
                   help="where the gains come from (default analytic: the closed form at each channel's plant)")
    p.set_defaults(handler=run)


def run(args) -> int:
    from ..jobs.designs import resolve_design
    from ..jobs.vehicle import vehicle_study
    from .main import emit, load_study_problem

    problem = load_study_problem(args)
    study = vehicle_study(problem, resolve_design(problem, args.design))  # the same design as every sub-command's
    result = study.to_dict()
    emit(args, problem, result, lambda: render(study, result), lambda out: _write_figures(study, out))
    if study.failures:
        # Everything computed is already out; the exit code says the design does not hold on the vehicle.
        print(f"maglev-opt: design failure: {'; '.join(study.failures)}", file=sys.stderr)
        return DesignFailure.exit_code
    return 0


def _write_figures(study, out_dir):
    from ..report import vehicle_figures  # matplotlib, only with --out

    return vehicle_figures.write_all(study, out_dir)


def _eig(z: dict) -> str:
    return f"{z['re']:.6g} {'+-' if z['im'] else ''}{abs(z['im']):.6g}j" if z["im"] else f"{z['re']:.6g}"


def _loop_rows(result: dict) -> list[tuple[str, str]]:
    st, cert = result["stability"], result["certificate"]
    rows = [("states", f"{result['states']} (full loop)")]
    if result["form"].startswith("worksheet"):
        rows.append(("module loop", f"spectral abscissa {st['spectral_abscissa']:.6g} 1/s; certificate {cert['module_block']['status']}"
                     + (f", decay rate {cert['module_block']['decay_rate']:.6g} 1/s" if cert["module_block"]["certified"] else "")
                     + f" (one check, {cert['module_block']['identical_copies']} identical modules)"))
        rows.append(("body (eq. 29-32)", st["body"]))
        rows.append(("vehicle certificate", f"{cert['status']}: {cert['reason']}"))
        return rows
    mm = st["marginal_modes"]
    rows.append(("stability", ("stable" if st["stable"] else "UNSTABLE") + f" on the {st['states']}-state quotient by the "
                 f"{mm['count']} force-free integrator combinations"))
    rows.append(("spectral abscissa", f"{st['spectral_abscissa']:.6g} 1/s (quotient)"))
    if not st["stable"]:
        shares = ", ".join(f"{k} {v:.0%}" for k, v in st["mode_energy_shares"].items() if v >= 0.005)
        rows.append(("offending mode", f"{_eig(st['offending_eigenvalue'])} rad/s ({st['frequency_hz']:.4g} Hz); kinetic energy: {shares}"))
    seen = mm.get("seen_in")
    marginal = (f"{mm['count']} at eigenvalue 0: module-integrator combinations whose forces cancel on the body")
    if seen is not None:
        visible = [k for k, v in seen.items() if v]
        hidden = [k for k, v in seen.items() if not v]
        marginal += f"; seen in {', '.join(visible) or 'no output'}, not in {', '.join(hidden)}"
    rows.append(("marginal modes", marginal))
    drift = mm.get("drift_offset_module_1")
    if drift:
        rate = max(abs(r) for r in drift["sc_ampere_turn_rate_per_offset"])
        rows.append(("drift", f"a 1 mm rail offset under module 1 alone (no rigid motion matches it) leaves {drift['steady_gap_error_1_per_offset'] * 1e3:.4g} um "
                     f"steady gap error there and ramps the superconducting currents at up to {rate * 1e-3 * 1e-3:.4g} kA_turn/s per mm, forever"))
    if cert.get("status") == "certified" or cert.get("blocks"):
        blocks = cert["blocks"]
        body = next(iter(blocks.values()))
        free = [b for k, b in blocks.items() if k.startswith("force-free")]
        what = (f"{cert['status']}, decay rate {cert['decay_rate']:.6g} 1/s" if cert["certified"] else cert["status"])
        rows.append(("certificate", f"{what}: exact check of the {body['states']}-state body block ({body['status']})"
                     + (f" and of each of the {len(free)} {free[0]['states']}-state force-free controller blocks "
                        f"({'all certified' if all(b['certified'] for b in free) else 'not all certified'})" if free else "")
                     + f"; block coupling {cert['coupling_bound']:.3g} <= tolerated {cert['tolerated_coupling']:.3g}"
                     if cert["certified"] else f"{what}: block coupling {cert['coupling_bound']:.3g}, tolerated {cert['tolerated_coupling']:.3g}"))
        rows.append(("certificate scope", f"{cert['scope']}; {cert['time_s']:.3g} s, exact checks {cert['exact_check_time_s']:.3g} s"))
    else:
        rows.append(("certificate", f"{cert['status']} ({cert.get('reason', '')})"))
    return rows


def _motion_text(name: str, motion: dict, show) -> str:
    def value(k, v):
        return show.length(v["peak"]) if k in ("y", "z", "z_rel") else f"{v['peak'] * 57.29577951308232:.4g} deg"

    gaps = motion.get("gaps")
    parts = []
    if gaps:
        parts.append(f"gap error {show.length(gaps['peak'])} at {gaps['time']:.3g} s (module {gaps['worst_module']}, worst of {len(gaps['per_module_sampled'])})")
    if name == "descent":
        # The body follows the guideway down: its absolute heave is the drop, the tracking error is what matters.
        parts.append(f"heave relative to the guideway {value('z_rel', motion['z_rel'])} at {motion['z_rel']['time']:.3g} s "
                     f"(absolute heave {show.length(motion['z']['peak'])}, the descent itself)")
        names = [k for k in motion if k not in ("z", "z_rel", "gaps")]
    else:
        names = [k for k in motion if k not in ("z_rel", "gaps")]
    parts += [f"{k} {value(k, motion[k])} at {motion[k]['time']:.3g} s" for k in names]
    return "; ".join(parts)


def _nonlinear_text(r: dict, show) -> str:
    if r.get("min_gap") is None:
        return f"FAIL ({r['failure']})"
    from ..jobs.vehicle import nonlinear_verdict

    verdict = "PASS" if r["passed"] else f"FAIL ({nonlinear_verdict(r)}, stopped at {r['end_time']:.4g} s)"
    if "peak_voltage" in r:  # a normal-conducting magnet's circuit
        return (f"min gap {show.length(r['min_gap'])}, peak current swing {show.ampere_turns(r['peak_coil_current'])}, "
                f"peak voltage {r['peak_voltage']:.4g} V, {'saturated' if r['saturated'] else 'not saturated'}, {verdict}")
    return (f"min gap {show.length(r['min_gap'])}, peak coil {show.ampere_turns(r['peak_coil_current'])}, "
            f"{'saturated' if r['saturated'] else 'not saturated'}, {verdict}")


def render(study, result: dict) -> str:
    show = Display(study.problem.display)
    parts = [f"maglev-opt vehicle: {study.problem.name} ({study.problem.mode} mode, {study.form}, {study.structure} controller, {study.design} gains)",
             table(_loop_rows(result), "Closed loop")]
    rows = [(name, _motion_text(name, motion, show)) for name, motion in result["motions"].items()]
    if rows:
        parts.append(table(rows, "Responses (peak |value|, exact)"))
    elif not result["stability"]["stable"]:
        parts.append("Responses: none simulated (the vehicle loop is unstable)")
    if result["lift"]:
        parts.append(table([("heave per unit gap shift", f"{result['lift']['heave_per_gap']:.6g} (1/cos cant = {result['lift']['expected_heave_per_gap']:.6g})"),
                            ("sway per unit gap shift", f"{result['lift']['sway_per_gap']:.3g}")], "Left and right in unison"))
    nl = [(name, _nonlinear_text(r, show)) for name, r in result["nonlinear"].items()]
    if nl:
        parts.append(table(nl, "One module loop on the nonlinear magnet (heave of a module, the problem's plant)"))
    if "module" in result["ride"]:
        ride = result["ride"]["module"]
        e, mc = ride["exact"], ride["monte_carlo"] or {}
        parts.append(table([("RMS gap error", f"{show.length(e['rms_gap_error'])} (Monte Carlo {show.length(mc.get('rms_gap_error', float('nan')))})"),
                            ("RMS coil current", f"{show.ampere_turns(e['rms_coil_current'])} (Monte Carlo {show.ampere_turns(mc.get('rms_coil_current', float('nan')))})"),
                            ("RMS acceleration", f"{e['rms_acceleration']:.4g} m/s^2 (Monte Carlo {mc.get('rms_acceleration', float('nan')):.4g})"),
                            ("Wk-weighted RMS", f"{e['weighted_rms_acceleration']:.4g} m/s^2: {ride['comfort']['reaction']} (ISO 2631-1)")],
                           f"Ride quality at {ride['speed'] * 3.6:.4g} km/h (module, exact; Monte Carlo cross-check)"))
    if "vehicle_heave_in_unison" in result["ride"]:
        v = result["ride"]["vehicle_heave_in_unison"]["exact"]
        parts.append(table([("RMS gap error", show.length(v["rms_gap_error"])), ("RMS coil current", show.ampere_turns(v["rms_coil_current"])),
                            ("Wk-weighted RMS", f"{v['weighted_rms_acceleration']:.4g} m/s^2")],
                           "Ride quality, vehicle heave with every module on the same profile (exact)"))
    return "\n\n".join(parts)
