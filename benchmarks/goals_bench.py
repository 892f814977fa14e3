"""Issue #20's speed goals not in issue #29's table (peaks_bench), each measured as a whole process or a whole job on this machine, beside its goal.

Every row is a figure taken in this run, never copied from an earlier one; where a row would take hours (the
tuned 50 x 50 sweep) it is extrapolated from a measured grid, and its label says so. Nothing passes or fails:
the README says by how much each goal is missed and why.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WORKSHEET = ROOT / "problems" / "worksheet.toml"
SWEEP = ROOT / "problems" / "sweep.toml"

__all__ = ["goal_figures"]

def _command() -> list[str]:
    script = Path(sys.executable).with_name("maglev-opt")
    return [str(script)] if script.exists() else [sys.executable, "-m", "maglev_opt.cli.main"]


def _wall(argv: list[str], ok=(0,)) -> float:
    t0 = time.perf_counter()
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, env=os.environ.copy())
    elapsed = time.perf_counter() - t0
    if done.returncode not in ok:
        raise RuntimeError(f"{' '.join(map(str, argv))} exited {done.returncode}: {done.stderr.decode(errors='replace')[-300:]}")
    return elapsed


def _stage_seconds(summary: Path) -> dict:
    data = json.loads(summary.read_text())
    return {name: stage.get("seconds") for name, stage in data.get("stages", {}).items()}


def goal_figures(repeats: int = 3) -> dict:
    """(what, measured, goal) rows of issue #20's table, in its order."""
    from startup_bench import startup_figures  # benchmarks/ is on sys.path

    rows = {}
    start = startup_figures(repeats=5)
    rows["maglev-opt --help, whole process [s]"] = (start["maglev-opt --help, whole process [s]"], "<= 0.3")
    rows["maglev-opt analytic worksheet.toml, whole process [s]"] = (start["maglev-opt analytic worksheet.toml, whole process [s]"], "<= 1")
    rows["  its import floor (numpy, scipy.linalg, casadi, pint + registry) [s]"] = (start["floor: all four + registry (analytic's floor) [s]"], "")
    # The module-loop and modal tunes, the 5 x 5 sweep and the README session are issue #29's rows (peaks_bench).
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        _wall([*_command(), "run", str(WORKSHEET), "--out", d], ok=(0, 1))
        rows["make run study on problems/worksheet.toml (whole process) [s]"] = (time.perf_counter() - t0, "<= 30")
        for name, seconds in _stage_seconds(Path(d) / "summary.json").items():
            rows[f"  its {name} stage [s]"] = (seconds, "")
    with tempfile.TemporaryDirectory() as d:
        _wall([*_command(), "run", str(WORKSHEET), "--set", 'controller.sample_rate="4 kHz"', "--out", d], ok=(0, 1))
        rows["export stage at 4 kHz (run with controller.sample_rate) [s]"] = (_stage_seconds(Path(d) / "summary.json").get("export"), "<= 60")
    n = int(os.environ.get("MAGLEV_BENCH_TUNED_POINTS", "5"))
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        _wall([*_command(), "sweep", str(SWEEP), "--workers", "2", "--out", d, "--set", f"sweep.mass_points={n}",
               "--set", f"sweep.nominal_gap_points={n}"], ok=(0, 1))
        seconds = time.perf_counter() - t0
    label = "measured" if n == 50 else f"extrapolated from {n} x {n} = {n * n} points measured in {seconds:.0f} s"
    rows[f"tuned 50x50 sweep of problems/sweep.toml, 2 workers [s] ({label})"] = (seconds * 2500 / (n * n), "<= 300")
    return rows


def main() -> None:
    for label, (value, goal) in goal_figures().items():
        shown = f"{value:10.4g}" if isinstance(value, float) else f"{value!s:>10}"
        print(f"  {label:<86} {shown}   goal {goal}")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    main()
