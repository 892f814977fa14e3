"""Where a tuning spends its time (issues #20 and #29): one cold solve under cProfile, cut into its phases.

``python benchmarks/profile_tune.py [module|modal]`` prints one table: the imports (a fresh interpreter), then
each phase's cumulative time inside the solve, read from the profile by the functions that implement it. A
phase nested in another is shown indented under it, so a column does not add up across nesting levels.
cProfile's own overhead inflates Python-heavy phases a little; the wall times beside it are without it.
"""

from __future__ import annotations

import cProfile
import json
import pstats
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: (label, depth, the functions whose cumulative time is the phase: (file suffix, function name)).
PHASES = (
    ("solve", 0, [("design/tuning.py", "solve")]),
    ("rows and the screen of the starts (92 designs, batched; the objective's scale)", 1, [("design/tuning.py", "rows")]),
    ("the coarse starts (Pade-6), waited for (forked workers: their inside is not profiled)", 1,
     [("maglev_opt/parallel.py", "fork_map")]),
    ("lockstep SLSQP rounds (polish; and the coarse starts where they run here)", 1, [("design/tuning.py", "_solve_many")]),
    ("rows and Jacobians: evaluate_many", 2, [("design/rows.py", "evaluate_many")]),
    ("time peaks: refinement and gradients", 3, [("design/rows.py", "_time_values")]),
    ("frequency features: Ms, crossovers (exact delay)", 3, [("design/rows.py", "_frequency_values")]),
    ("loop data: CasADi matrices, eigendecompositions", 3, [("design/rows.py", "_data")]),
    ("rescans at each solution: scan_many", 2, [("design/rows.py", "scan_many")]),
    ("vertex polish (HiGHS LP + Newton)", 2, [("design/tuning.py", "_vertex")]),
    ("KKT residuals (NNLS)", 2, [("design/optimality.py", "kkt_residuals")]),
    ("the pure check (every limit, every model)", 1, [("analysis/check.py", "check")]),
    ("time peaks (Pade-16 modal sums, refined)", 2, [("analysis/check.py", "time_peaks")]),
    ("their verification (expm, Pade-28)", 2, [("analysis/check.py", "_verify_time_peaks")]),
    ("margins and Ms with the exact delay", 2, [("analysis/frequency.py", "features")]),
    ("feasibility phase (where no design was found)", 1, [("design/tuning.py", "_feasibility")]),
)


def _cumulative(stats: pstats.Stats, suffix: str, name: str) -> float:
    # The outermost frames only: a recursive or re-entrant function's own time is counted once.
    return sum(ct for (file, _, func), (_, _, _, ct, _) in stats.stats.items() if file.endswith(suffix) and func == name)


def import_seconds() -> float:
    code = "import time; t0 = time.perf_counter(); import maglev_opt.design.tuning, maglev_opt.problem; print(time.perf_counter() - t0)"
    return float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT).stdout)


def profile(kind: str = "module") -> list[tuple[str, float]]:
    from maglev_opt.design.tuning import Tuner
    from maglev_opt.problem import load_problem

    rows = [("imports (fresh interpreter: tuning, problem)", import_seconds())]
    if kind == "module":  # the module loop alone (9 models): what a sweep point tunes
        problem = load_problem(ROOT / "problems" / "worksheet.toml", ['controller.structure="decentralized"'])
        make = [lambda: Tuner(problem)]
    else:
        from maglev_opt.vehicle import channel_set

        problem = load_problem(ROOT / "problems" / "worksheet.toml")
        make = [lambda ch=ch: Tuner(problem, **ch.tuner_options) for ch in channel_set(problem).channels]
    profiler = cProfile.Profile()
    t0 = time.perf_counter()
    profiler.enable()
    results = []
    for build in make:  # in this process, in order: the profile sees every channel
        tuner = build()
        results.append(tuner.solve())
    t_json = time.perf_counter()
    text = json.dumps([r.to_dict() for r in results], default=str)
    json_s = time.perf_counter() - t_json
    profiler.disable()
    wall = time.perf_counter() - t0
    stats = pstats.Stats(profiler)
    for label, depth, functions in PHASES:
        rows.append(("  " * depth + label, float(sum(_cumulative(stats, f, n) for f, n in functions))))
    rows.append(("JSON of the results", json_s))
    rows.append((f"total in-process, under the profiler ({len(results)} solve(s), {len(text) // 1000} kB of JSON)", wall))
    rows.append(("status", ", ".join(r.status.value for r in results)))
    return rows


def main() -> None:
    kind = sys.argv[1] if len(sys.argv) > 1 else "module"
    for label, value in profile(kind):
        print(f"  {label:<80} {value:8.3f}" if isinstance(value, float) else f"  {label:<80} {value}")


if __name__ == "__main__":
    main()
