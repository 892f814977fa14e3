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


def tuner_figures() -> dict:
    """Build, cold and warm solves: closed-form mode on the worksheet, tuning mode on an Ms-limited worksheet."""
    from .design.tuning import Tuner
    from .problem import load_problem

    out = {}
    closed = load_problem(ROOT / "problems" / "closed_form.toml")
    t0 = time.perf_counter()
    tuner = Tuner(closed)
    out["closed-form mode: build [ms]"] = 1e3 * (time.perf_counter() - t0)
    first = tuner.solve()
    out["closed-form mode: cold solve, IPOPT only [ms]"] = 1e3 * statistics.median(tuner.solve().solver["solve_time_s"] for _ in range(5))
    out["closed-form mode: warm solve, IPOPT only [ms]"] = 1e3 * statistics.median(
        tuner.solve(warm_start=first.warm_start).solver["solve_time_s"] for _ in range(5))
    out["closed-form mode: solve incl. independent check [ms]"] = 1e3 * median_time(lambda: tuner.solve(warm_start=first.warm_start), 3)
    ms_only = load_problem(ROOT / "problems" / "worksheet.toml", [
        'constraints.gust_gap="0 in"', 'constraints.descent_gap="0 in"', 'constraints.phase_margin="0 deg"',
        'constraints.delay_margin="0 s"', 'constraints.coil_limit_scenarios="none"', "constraints.max_sensitivity=2.0",
        "uncertainty.mass_min=1.0", "uncertainty.mass_max=1.0", "uncertainty.stiffness=0.0", "uncertainty.current_gain=0.0"])
    t0 = time.perf_counter()
    tuner = Tuner(ms_only)
    out["tuning mode (Ms <= 2, nominal model): build [s]"] = time.perf_counter() - t0
    cold = tuner.solve()
    out["tuning mode: status"] = cold.status.value
    out["tuning mode: cold solve, IPOPT only [ms]"] = 1e3 * cold.solver["solve_time_s"]
    out["tuning mode: warm solve, IPOPT only [ms]"] = 1e3 * statistics.median(
        tuner.solve(warm_start=cold.warm_start).solver["solve_time_s"] for _ in range(3))
    return out


def main() -> None:
    sections = {"foundation": foundation_figures, "tuner": tuner_figures}
    from .certify.bench import bench as certify_bench
    from .sweep.bench import bench as sweep_bench

    sections["certificates"] = certify_bench
    sections["sweeps"] = sweep_bench
    for name, fn in sections.items():
        print(f"== {name} (medians)")
        for label, value in fn().items():
            print(f"  {label:<55} {value:10.3f}" if isinstance(value, float) else f"  {label:<55} {value}")


if __name__ == "__main__":
    main()
