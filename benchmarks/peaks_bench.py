"""Issue #29's goal table: the tuner on peaks, each row measured in this run as a whole process (or a whole job) on
this machine, beside its goal, with an independent yardstick.

The yardstick is written apart from the tuner's NLP: scipy's SLSQP with finite differences (scipy's own 2-point
steps) on the pure check's limits as a user would pose them (one margin per limit, worst over the models; the
objective the check's), over the same variables and gain box, from the closed form and from the tuner's optimum.
An objective row is met when the tuner's optimum is at the yardstick's best strictly-feasible optimum or below
(relative 1e-6: the last digits of an optimum are not a goal).

``python benchmarks/peaks_bench.py`` prints the table; ``make bench`` runs it as one section. Nothing passes or
fails: the closing note of issue #29 quotes the table, and a row not met blocks the issue.
"""

from __future__ import annotations

import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WORKSHEET = ROOT / "problems" / "worksheet.toml"
TRANSRAPID = ROOT / "problems" / "transrapid.toml"
SWEEP = ROOT / "problems" / "sweep.toml"
#: An optimum's last digits are not a goal: "at the yardstick's optimum or below" within this, relative.
SAME = 1e-6

__all__ = ["goal_rows", "yardstick"]

#: A cold module-loop tune as a whole process (the problem's 9 models, the decentralized loop): imports, problem,
#: screen, 8 starts, polish and check; then, in the same process, warm solves (a sweep's next point) and checks.
_MODULE_LOOP = """
import json, sys, time
t0 = time.perf_counter()
from maglev_opt.design.tuning import Tuner
from maglev_opt.problem import load_problem
problem = load_problem(sys.argv[1], ['controller.structure="decentralized"'])
tuner = Tuner(problem)
cold = tuner.solve()
t1 = time.perf_counter()
print(json.dumps({"cold_in_process_s": t1 - t0, "status": cold.status.value, "objective": cold.objective,
                  "gains": list(cold.gains.vector), "violated": [c.name for c in cold.violated],
                  "reached_best": cold.solver.get("multistart", {}).get("reached_best"),
                  "starts": cold.solver.get("multistart", {}).get("starts")}), flush=True)
if len(sys.argv) > 2:  # the warm solves and checks, after the cold figure is out (the parent times the cold exit)
    warm, checks = [], []
    for _ in range(5):
        a = time.perf_counter(); w = tuner.solve(warm_start=cold.warm_start); warm.append(time.perf_counter() - a)
    for _ in range(21):
        a = time.perf_counter(); tuner.posing.check(cold.gains.vector); checks.append(time.perf_counter() - a)
    print(json.dumps({"warm_s": sorted(warm)[2], "warm_status": w.status.value, "check_s": sorted(checks)[10]}))
"""


def _cli() -> list[str]:
    script = Path(sys.executable).with_name("maglev-opt")
    return [str(script)] if script.exists() else [sys.executable, "-m", "maglev_opt.cli.main"]


def _env() -> dict:
    return dict(os.environ, OPENBLAS_NUM_THREADS=os.environ.get("OPENBLAS_NUM_THREADS", "1"))


def _timed(argv: list[str], ok=(0,)) -> tuple[float, str]:
    t0 = time.perf_counter()
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, env=_env())
    elapsed = time.perf_counter() - t0
    if done.returncode not in ok:
        raise RuntimeError(f"{' '.join(map(str, argv))} exited {done.returncode}: {done.stderr[-400:]}")
    return elapsed, done.stdout


# ---------------------------------------------------------------------- the yardstick
def yardstick(problem, channel=None, designs=()) -> dict:
    """SLSQP with finite differences on the check's limits, over the tuner's variables and box.

    Returns the best strictly-feasible optimum found from the closed form and from each of ``designs`` (gain
    vectors [Ka, Kv, Ki, Kf]): {"objective", "solves", "seconds", "check_calls"}.
    """
    import numpy as np
    import scipy.optimize

    from maglev_opt.analysis.limits import normalized_violation
    from maglev_opt.design.rows import Parametrization
    from maglev_opt.design.tuning import Tuner

    tuner = Tuner(problem, **(channel.tuner_options if channel is not None else {}))
    plant = tuner.model.plant
    param = Parametrization(tuple(tuner.reference(plant).vector), tuner.independent)
    span = math.log(tuner.spec.gain_range)
    bandwidth = tuner.bandwidth
    cache: dict = {}

    def table(z):
        key = tuple(np.round(z, 15))
        if key not in cache:
            cache[key] = tuner.posing.check(param.gains(z))
        return cache[key]

    def margins(z):
        # One margin per limit (worst over the models), >= 0 where it holds strictly: the value pushed to the wrong
        # side by its stated tolerance (normalized_violation), less 1e-9 for SLSQP's own feasibility tolerance.
        out = []
        for c in table(z).limits:
            if c.key.kind == "gain_range":
                continue
            if c.bound == 0:  # stability: the spectral abscissa, in bandwidths
                out.append(-c.value / bandwidth if math.isfinite(c.value) else -1e3)
            else:
                v = normalized_violation(c)
                out.append(-v - 1e-9 if math.isfinite(v) else -1e3)
        return np.array(out)

    def objective(z):
        value = table(z).objective
        return value / scale if value is not None and math.isfinite(value) else 1e3

    scale = tuner.posing.check(param.gains(np.zeros(param.size))).objective or 1.0
    best, solves, t0 = None, [], time.perf_counter()
    reference = param.variable_values(param.reference)
    starts = [np.log(np.array(param.variable_values(g)) / np.array(reference)) for g in designs]
    for z0 in [np.zeros(param.size), *starts]:
        res = scipy.optimize.minimize(objective, z0, method="SLSQP", bounds=[(-span, span)] * param.size,
                                      constraints=[{"type": "ineq", "fun": margins}], options={"ftol": 1e-12, "maxiter": 200})
        found = table(res.x)
        ok = not found.violated
        solves.append({"start": "closed form" if not solves else "the tuner's optimum", "success": bool(res.success),
                       "objective": found.objective, "strictly_feasible": ok, "iterations": int(res.nit)})
        if ok and (best is None or found.objective < best.objective):
            best = found
    return {"objective": None if best is None else best.objective, "solves": solves, "seconds": time.perf_counter() - t0,
            "check_calls": len(cache)}


def _at_or_below(tool: float | None, yard: float | None) -> bool:
    return tool is not None and (yard is None or tool <= yard * (1 + SAME))


# ---------------------------------------------------------------------- the table
def goal_rows(repeats: int = 3) -> list[tuple[str, str, str, bool]]:
    """(what, measured, goal, met) in the issue's order."""
    from maglev_opt.problem import load_problem
    from maglev_opt.vehicle import channel_set

    rows = []
    # Module loop: cold whole processes (medians of 3), then warm and check in one more process.
    colds = []
    for _ in range(repeats):
        seconds, out = _timed([sys.executable, "-c", _MODULE_LOOP, str(WORKSHEET)])
        colds.append((seconds, json.loads(out.strip().splitlines()[0])))
    _, out = _timed([sys.executable, "-c", _MODULE_LOOP, str(WORKSHEET), "warm"])
    first, later = (json.loads(line) for line in out.strip().splitlines())
    cold_s = statistics.median(s for s, _ in colds)
    rows.append(("module loop, 9 models, 8 starts, cold, whole process [s]", f"{cold_s:.3g}", "<= 1.5", cold_s <= 1.5))
    rows.append(("the same, warm (a sweep's next point) [s]", f"{later['warm_s']:.3g}", "<= 0.15", later["warm_s"] <= 0.15))
    rows.append(("check of one design at 9 models [ms]", f"{1e3 * later['check_s']:.3g}", "<= 50", later["check_s"] <= 0.05))

    # The modal worksheet tune, whole process.
    runs = [_timed([*_cli(), "tune", str(WORKSHEET), "--json", "--quiet"]) for _ in range(repeats)]
    modal_s = statistics.median(s for s, _ in runs)
    modal = json.loads(runs[-1][1])
    rows.append(("maglev-opt tune problems/worksheet.toml (modal, 4 channels) [s]", f"{modal_s:.3g}", "<= 4", modal_s <= 4))

    objective, violated = first["objective"], first["violated"]
    rows.append(("default module loop: objective [m], every limit passing the strict check",
                 f"{objective:.7g} ({first['status']}, {len(violated)} violated)", "<= 4.8433e-05",
                 first["status"] == "optimal" and not violated and objective <= 4.8433e-5))
    rows.append(("default module loop: starts that reach the best", f"{first['reached_best']} of {first['starts']}", ">= 6 of 8",
                 (first["reached_best"] or 0) >= 6))

    # The Transrapid section: every channel, once (a long run).
    tr_s, out = _timed([*_cli(), "tune", str(TRANSRAPID), "--json", "--quiet"], ok=(0, 1))
    tr = json.loads(out)
    rolls = {n: c for n, c in tr["channels"].items() if n.endswith("_roll")}
    worst_roll = max((c["objective"] or math.inf) for c in rolls.values())
    rows.append((f"problems/transrapid.toml, roll channels (whole tune {tr_s:.0f} s)",
                 f"{', '.join(sorted({c['status'] for c in rolls.values()}))}, {worst_roll:.6g} m", "optimal, <= 2.0637e-05 m",
                 all(c["status"] == "optimal" for c in rolls.values()) and worst_roll <= 2.0637e-5))

    def yard_rows(path, result, names, label):
        problem = load_problem(path)
        channels = {c.name: c for c in channel_set(problem).channels}
        parts, met, seconds = [], True, 0.0
        for name in names:
            c = result["channels"][name]
            g = c.get("gains")
            found = yardstick(problem, channels[name], designs=[[g[k] for k in ("Ka", "Kv", "Ki", "Kf")]] if g else [])
            seconds += found["seconds"]
            ok = c["status"] == "optimal" and _at_or_below(c["objective"], found["objective"])
            met &= ok
            yard = "none feasible" if found["objective"] is None else f"{found['objective']:.6g}"
            parts.append(f"{name} {c['objective']:.6g} vs {yard}")
        rows.append((f"{label} (tuner vs FD-SLSQP yardstick [m], {seconds:.0f} s)", "; ".join(parts), "at it or below", met))

    leads = [n for n in tr["channels"] if n.startswith("f1_") and not n.endswith("_roll")]
    yard_rows(TRANSRAPID, tr, leads, "problems/transrapid.toml, heave, pitch, sway and yaw")
    yard_rows(WORKSHEET, modal, list(modal["channels"]), "problems/worksheet.toml, its four channels")

    # A tuned 5 x 5 sweep on 2 workers, whole process.
    with tempfile.TemporaryDirectory() as d:
        sweep_s, _ = _timed([*_cli(), "sweep", str(SWEEP), "--workers", "2", "--out", d, "--quiet", "--set", "sweep.mass_points=5",
                             "--set", "sweep.nominal_gap_points=5"], ok=(0, 1))
    rows.append(("tuned 5x5 of problems/sweep.toml, 2 workers [s]", f"{sweep_s:.3g}", "<= 30", sweep_s <= 30))
    # The README's session as tests/test_api.py runs it verbatim, alone in a pytest process; then the whole file (the
    # session and the API's other tests). The row is read as the whole file: the stricter of the two.
    pytest = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"]
    session_s = statistics.median(_timed([*pytest, "tests/test_api.py", "-k", "readme_session_runs_verbatim"])[0] for _ in range(repeats))
    api_s = statistics.median(_timed([*pytest, "tests/test_api.py"])[0] for _ in range(repeats))
    rows.append((f"README session, tests/test_api.py (whole pytest process; the session's test alone {session_s:.3g} s) [s]",
                 f"{api_s:.3g}", "<= 10", api_s <= 10))
    return rows


def main() -> None:
    for what, measured, goal, met in goal_rows():
        print(f"  {what:<82} {measured:>24}   goal {goal:<26} {'met' if met else 'NOT MET'}")


if __name__ == "__main__":
    main()
