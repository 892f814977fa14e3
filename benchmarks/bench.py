"""``make bench``: speed figures as medians over repeated runs (benchmarks report; they never pass or fail)."""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def median_time(fn, repeats: int = 7) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def foundation_figures() -> dict:
    from maglev_opt.jobs.analytic import analytic_study
    from maglev_opt.model.closed_loop import LoopStructure, _loop_equations, evaluate
    from maglev_opt.problem import load_problem

    problem = load_problem(ROOT / "problems" / "worksheet.toml")
    structure = LoopStructure(coil_lag=True, sensor_filter=True, pade_order=2)
    gains = [1.5866e-4, 0.0252, 28.36, 8.08e6]
    plant = [61184.9, 4.92e7, 80.0]
    return {
        "closed-loop symbolic build, 7 states [ms]": 1e3 * median_time(lambda: _loop_equations(structure, broken=False), 5),
        "closed-loop numeric evaluation [us]": 1e6 * median_time(lambda: evaluate(structure, gains, plant, [5e-3, 1e3, 1e-3]), 50),
        "analytic study incl. exact responses [ms]": 1e3 * median_time(lambda: analytic_study(problem), 5),
    }


def tuner_figures(repeats: int = 3) -> dict:
    """Build, cold and warm solves in closed-form and tuning mode (in-process; the whole-process goals are in
    peaks_bench), and the candidate solvers on the same rows."""
    from maglev_opt.design.tuning import Tuner
    from maglev_opt.problem import load_problem

    out = {}
    closed = load_problem(ROOT / "problems" / "closed_form.toml")
    t0 = time.perf_counter()
    tuner = Tuner(closed)
    out["closed-form mode: build [ms]"] = 1e3 * (time.perf_counter() - t0)
    first = tuner.solve()
    out["closed-form mode: cold solve, IPOPT only [ms]"] = 1e3 * statistics.median(tuner.solve().solver["solve_time_s"] for _ in range(5))
    out["closed-form mode: solve incl. independent check [ms]"] = 1e3 * median_time(lambda: tuner.solve(warm_start=first.warm_start), 3)

    problem = load_problem(ROOT / "problems" / "worksheet.toml", ['controller.structure="decentralized"'])
    colds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        tuner = Tuner(problem)
        cold = tuner.solve()
        colds.append((time.perf_counter() - t0, cold))
    out["tuning mode (module loop, 9 models): status"] = cold.status.value
    out["tuning mode: objective, peak gust gap [m]"] = cold.objective
    out["tuning mode: cold solve, in-process, incl. screen, 8 starts, polish, check [s]"] = statistics.median(t for t, _ in colds)
    out["tuning mode: warm solve incl. the check [s]"] = median_time(lambda: tuner.solve(warm_start=cold.warm_start), repeats)
    out["tuning mode: the check alone [ms]"] = 1e3 * median_time(lambda: tuner.posing.check(cold.gains.vector), 21)
    for name, figures in solver_comparison(tuner, cold).items():
        for key, value in figures.items():
            out[f"solver {name}: {key}"] = value
    return out


def solver_comparison(tuner, cold) -> dict:
    """The solver question of issue #29 on one fixed set of rows: the rows the tuner's polish holds at its optimum,
    from the closed form's neighbourhood (the best screened start), solved by the tuner's SLSQP (scipy's, on the
    rows' exact derivatives) and by IPOPT through a CasADi Callback on the same rows and derivatives (L-BFGS
    Hessian). Each: its solve time (median of 3), its objective (SI) and the rows it leaves violated."""
    import casadi as ca
    import numpy as np

    from maglev_opt.design.sqp import solve_many

    rows = tuner.rows()
    lb, ub = tuner.bounds(rows)
    x_opt = np.asarray(cold.warm_start["x"], dtype=float)
    found = rows.scan(x_opt)
    starts, _ = tuner._starts(rows, lb, ub)
    x0 = tuner._feasible_epigraph(rows, starts[0], found)
    n = rows.n_x

    def fg(x):
        c, J = rows.evaluate(np.asarray(x, dtype=float).ravel(), found)
        f, g = tuner._objective(rows, np.asarray(x, dtype=float).ravel())
        return f, g, c, J

    def violated(x) -> int:
        return int(np.sum(rows.evaluate(x, found, gradient=False)[0] < -1e-9))

    out = {}
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        res = solve_many([x0], [(lb, ub)], lambda ks, points: [fg(p) for p in points], maxiter=200, ftol=1e-12)[0]
        times.append(time.perf_counter() - t0)
    out["SLSQP (the tuner's), exact derivatives"] = {"status": res.message, "solve [s]": statistics.median(times),
                                                    "objective [m]": float(res.x[rows.n_z]) * rows.objective_scale,
                                                    "violated rows": violated(res.x[:n])}
    m = len(fg(x0)[2])

    class Rows(ca.Callback):
        def __init__(self, name, jacobian: bool = False):
            ca.Callback.__init__(self)
            self.jacobian = jacobian
            self.construct(name, {})

        def get_n_in(self):
            return 1 if not self.jacobian else 2

        def get_n_out(self):
            return 1

        def get_sparsity_in(self, i):
            return ca.Sparsity.dense(n, 1) if i == 0 else ca.Sparsity.dense(m, 1)

        def get_sparsity_out(self, i):
            return ca.Sparsity.dense(m, n) if self.jacobian else ca.Sparsity.dense(m, 1)

        def eval(self, arg):
            _, _, c, J = fg(np.array(arg[0]).ravel())
            return [ca.DM(J)] if self.jacobian else [ca.DM(c)]

        def has_jacobian(self):
            return not self.jacobian

        def get_jacobian(self, name, inames, onames, opts):
            self._jac = Rows(name + "_J", jacobian=True)  # kept: CasADi does not own a Python callback
            x, out = ca.MX.sym("x", n), ca.MX.sym("g", m)
            return ca.Function(name, [x, out], [self._jac(x, out)], inames, onames, opts)

    name = "IPOPT via a CasADi Callback, exact Jacobian, L-BFGS"
    if not rows.peak_objective:  # the comparison poses the peak objective's epigraph variable only
        out[name] = {"status": "not posed: the problem's objective is not a peak"}
        return out
    g_rows = Rows("rows")
    x = ca.MX.sym("x", n)
    try:
        solver = ca.nlpsol("ipopt_rows", "ipopt", {"x": x, "f": x[rows.n_z], "g": g_rows(x)},
                           {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                            "ipopt.hessian_approximation": "limited-memory", "ipopt.tol": 1e-10, "ipopt.max_iter": 300})
    except RuntimeError as exc:  # the IPOPT plugin missing from the wheel: reported, not fatal
        out[name] = {"status": f"unavailable ({str(exc).splitlines()[0][:60]})"}
        return out
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        sol = solver(x0=x0, lbx=lb, ubx=ub, lbg=0.0, ubg=np.inf)
        times.append(time.perf_counter() - t0)
    xs = np.array(sol["x"]).ravel()
    out[name] = {"status": solver.stats()["return_status"], "solve [s]": statistics.median(times),
                 "objective [m]": float(xs[rows.n_z]) * rows.objective_scale, "violated rows": violated(xs)}
    return out


def modal_figures() -> dict:
    """``maglev-opt tune problems/worksheet.toml``'s design: the modal controller, one cold tuning per channel in this
    process (one run: it is long; the whole-process figure is in peaks_bench)."""
    from maglev_opt.design.tuning import Tuner
    from maglev_opt.problem import load_problem
    from maglev_opt.vehicle import channel_set

    problem = load_problem(ROOT / "problems" / "worksheet.toml")
    out, total = {}, 0.0
    for channel in channel_set(problem).channels:
        t0 = time.perf_counter()
        result = Tuner(problem, **channel.tuner_options).solve()
        elapsed = time.perf_counter() - t0
        total += elapsed
        out[f"channel {channel.name}: cold build + solve incl. screen, starts, polish, check [s]"] = elapsed
        out[f"channel {channel.name}: status, starts that reached the best"] = (
            f"{result.status.value}, {result.solver.get('multistart', {}).get('reached_best')}")
    out["modal tune, all channels (one run, one process, the cores for each channel's starts) [s]"] = total
    return out


def frames_vehicle(path: Path, frames: int = 8) -> Path:
    """A 32-magnet, 8-frame vehicle (issue #23's speed goal): transrapid.toml's frames and support magnets, repeated
    along a longer body, without its guidance magnets (lateral motion held by the air springs and the fringing field)."""
    import tomllib

    import tomli_w

    doc = tomllib.loads((ROOT / "problems" / "transrapid.toml").read_text())
    frame, lift = doc["vehicle"]["frames"][0], [m for m in doc["vehicle"]["magnets"] if m.get("role", "lift") == "lift"][:4]
    pitch = 6.192
    doc["vehicle"]["frames"], doc["vehicle"]["magnets"] = [], []
    for k in range(frames):
        x = (k - (frames - 1) / 2) * pitch
        doc["vehicle"]["frames"].append(dict(frame, name=f"f{k + 1}", x=f"{x} m"))
        for m in lift:
            dx = float(m["x"].split()[0]) - float(frame["x"].split()[0])
            doc["vehicle"]["magnets"].append(dict(m, name=f"f{k + 1}_{m['name'].split('_', 1)[1]}", carrier=f"f{k + 1}", x=f"{x + dx} m"))
    doc["plant"]["mass"] = f"{47 + 3 * frames} t"
    doc["vehicle"].pop("pitch_inertia"), doc["vehicle"].pop("yaw_inertia")  # the uniform car over the longer magnet span
    doc["problem"]["assumed"] = []
    path.write_text(tomli_w.dumps(doc))
    return path


def vehicle_figures() -> dict:
    """The vehicle stage (closed form, linear car, certificate, limits, nonlinear car; no Monte Carlo) on the worksheet's
    12 modules and on a 32-magnet, 8-frame vehicle, one run each (they are long): issue #23's goal is a ratio of 3."""
    import tempfile

    from maglev_opt.jobs.designs import resolve_design
    from maglev_opt.jobs.vehicle import vehicle_study
    from maglev_opt.problem import load_problem

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, path in (("worksheet.toml, 12 modules on the body", ROOT / "problems" / "worksheet.toml"),
                            ("32 magnets on 8 frames", frames_vehicle(Path(tmp) / "frames.toml"))):
            problem = load_problem(path)
            design = resolve_design(problem, "analytic")
            t0 = time.perf_counter()
            study = vehicle_study(problem, design, monte_carlo=False)
            out[f"{label}: vehicle stage [s]"] = time.perf_counter() - t0
            out[f"{label}: certificate [s]"] = float(study.certificate.get("time_s", float("nan")))
            out[f"{label}: states, status"] = f"{len(study.vehicle.state_names)}, {study.to_dict()['status']}"
    names = list(out)
    out["ratio of the stages (goal: at most 3)"] = out[names[3]] / out[names[0]]
    return out


def main() -> None:
    sections = {"foundation": foundation_figures, "tuner": tuner_figures, "modal tune (worksheet.toml)": modal_figures,
                "vehicle stage (issue #23)": vehicle_figures}
    from certify_bench import bench as certify_bench  # benchmarks/ is on sys.path: python benchmarks/bench.py
    from sweep_bench import bench as sweep_bench

    sections["certificates"] = certify_bench
    sections["sweeps"] = sweep_bench
    from goals_bench import goal_figures
    from peaks_bench import goal_rows
    from study_bench import goal_rows as study_rows

    sections["issue #30's goals: a whole study in seconds (whole processes; measured, goal, met)"] = lambda: {
        what: f"{measured}   goal {goal}   {'met' if met else 'NOT MET'}" for what, measured, goal, met in study_rows()}
    sections["issue #29's goals (whole processes; measured, goal, met)"] = lambda: {
        what: f"{measured}   goal {goal}   {'met' if met else 'NOT MET'}" for what, measured, goal, met in goal_rows()}
    sections["issue #20's goals (whole processes; value, then goal)"] = lambda: {k: f"{v:.4g}   goal {g}" if isinstance(v, float) else f"{v}   goal {g}"
                                                                              for k, (v, g) in goal_figures().items()}
    # `python benchmarks/bench.py vehicle certificates`: only the sections whose names contain a word given
    wanted = [w.lower() for w in sys.argv[1:]]
    for name, fn in sections.items():
        if wanted and not any(w in name.lower() for w in wanted):
            continue
        print(f"== {name} (medians)")
        for label, value in fn().items():
            print(f"  {label:<70} {value:10.4g}" if isinstance(value, float) else f"  {label:<70} {value}")


if __name__ == "__main__":
    main()
