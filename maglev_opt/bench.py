"""``make bench``: speed figures as medians over repeated runs (benchmarks report; they never pass or fail)."""

from __future__ import annotations

import statistics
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
    from .jobs.analytic import analytic_study
    from .model.closed_loop import LoopStructure, _loop_equations, evaluate
    from .problem import load_problem

    problem = load_problem(ROOT / "problems" / "worksheet.toml")
    structure = LoopStructure(coil_lag=True, sensor_filter=True, pade_order=2)
    gains = [1.5866e-4, 0.0252, 28.36, 8.08e6]
    plant = [61184.9, 4.92e7, 80.0]
    return {
        "closed-loop symbolic build, 7 states [ms]": 1e3 * median_time(lambda: _loop_equations(structure, broken=False), 5),
        "closed-loop numeric evaluation [us]": 1e6 * median_time(lambda: evaluate(structure, gains, plant, [5e-3, 1e3, 1e-3]), 50),
        "analytic study incl. exact responses [ms]": 1e3 * median_time(lambda: analytic_study(problem), 5),
    }


def main() -> None:
    sections = {"foundation": foundation_figures}
    try:
        from .certify.bench import bench as certify_bench

        sections["certificates"] = certify_bench
    except ImportError:
        pass
    for name, fn in sections.items():
        print(f"== {name} (medians)")
        for label, value in fn().items():
            print(f"  {label:<55} {value:10.3f}" if isinstance(value, float) else f"  {label:<55} {value}")


if __name__ == "__main__":
    main()
