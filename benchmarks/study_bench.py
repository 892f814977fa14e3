"""Issue #30's goal table: a whole study in seconds, each row measured in this run as a whole process on this machine.

Rows, in the issue's order: the ``make run`` study (median of ``repeats`` whole processes) and, from the same runs'
summary.json, its vehicle stage and its certificate + robustness + analytic stages; the export stage at 4 kHz; the
Transrapid study; the vehicle stage on 32 magnets and 8 frames against the worksheet's 12 modules (``bench.py``'s
vehicle section, one run each); ``make test`` and ``make test-fast`` on the machine's cores.

``python benchmarks/study_bench.py`` prints the table (``SKIP_LONG=1`` leaves out the Transrapid study and the two
test suites, which take minutes). Nothing passes or fails here: the closing note of issue #30 quotes the table, and
a row not met blocks the issue.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/: the sibling benches' helpers
from goals_bench import _command as _cli  # noqa: E402 - the one CLI and summary reader of the benches
from goals_bench import _stage_seconds

ROOT = Path(__file__).resolve().parent.parent
WORKSHEET = ROOT / "problems" / "worksheet.toml"
TRANSRAPID = ROOT / "problems" / "transrapid.toml"

__all__ = ["goal_rows"]


def _timed(argv: list[str], ok=(0, 1)) -> float:
    seconds, code, tail = _run(argv)
    if code not in ok:
        raise RuntimeError(f"{' '.join(map(str, argv))} exited {code}: {tail}")
    return seconds


def _run(argv: list[str]) -> tuple[float, int, str]:
    """(seconds, exit code, the output's last lines) of a whole process."""
    t0 = time.perf_counter()
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, env=os.environ.copy())
    tail = (done.stdout + done.stderr).decode(errors="replace").strip().splitlines()[-3:]
    return time.perf_counter() - t0, done.returncode, " | ".join(tail)


def _stages(out: Path) -> dict:
    return {name: seconds or 0.0 for name, seconds in _stage_seconds(out / "summary.json").items()}


def _row(what: str, seconds: float, goal: float, detail: str = "") -> tuple[str, str, str, bool]:
    return what, f"{seconds:.3g}" + (f" ({detail})" if detail else ""), f"<= {goal:g}", seconds <= goal


def goal_rows(repeats: int = 3, show=None) -> list[tuple[str, str, str, bool]]:
    """(what, measured, goal, met) in the issue's order; ``show(row)`` is called on each as soon as it is measured."""
    rows = _Rows(show)
    runs = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as d:
            seconds = _timed([*_cli(), "run", str(WORKSHEET), "--out", d, "--quiet"])
            runs.append((seconds, _stages(Path(d))))
    study = statistics.median(s for s, _ in runs)
    rows.append(_row("maglev-opt run problems/worksheet.toml, whole process [s]", study, 30, f"median of {repeats}"))
    vehicle = statistics.median(st["vehicle"] for _, st in runs)
    rows.append(_row("  its vehicle stage [s]", vehicle, 8))
    three = statistics.median(st["certificate"] + st["robustness"] + st["analytic"] for _, st in runs)
    rows.append(_row("  its certificate + robustness + analytic stages [s]", three, 5))
    with tempfile.TemporaryDirectory() as d:
        _timed([*_cli(), "run", str(WORKSHEET), "--set", 'controller.sample_rate="4 kHz"', "--out", d, "--quiet"])
        rows.append(_row("export stage at 4 kHz (run with controller.sample_rate) [s]", _stages(Path(d))["export"], 60))
    if not os.environ.get("SKIP_LONG"):
        with tempfile.TemporaryDirectory() as d:
            seconds = _timed([*_cli(), "run", str(TRANSRAPID), "--out", d, "--quiet"])
            stages = ", ".join(f"{k} {v:.0f}" for k, v in _stages(Path(d)).items() if v >= 1)
            rows.append(_row("maglev-opt run problems/transrapid.toml, whole process [s]", seconds, 300, stages))
    from bench import vehicle_figures

    ratio = vehicle_figures()["ratio of the stages (goal: at most 3)"]
    rows.append(_row("vehicle stage, 32 magnets on 8 frames against the 12 modules [ratio]", ratio, 3))
    if not os.environ.get("SKIP_LONG"):
        cores = os.cpu_count() or 1
        for target, goal in (("test", 480), ("test-fast", 120)):
            seconds, code, tail = _run(["make", "-s", target])
            what, measured, bound, met = _row(f"make {target} on {cores} cores [s]", seconds, goal, tail[-60:])
            rows.append((what, measured if code == 0 else f"{measured}, FAILED (exit {code})", bound, met and code == 0))
    return list(rows)


class _Rows(list):
    """The rows so far; each shown as it is appended (a long table prints what it has measured before any later row)."""

    def __init__(self, show):
        super().__init__()
        self.show = show

    def append(self, row) -> None:
        super().append(row)
        if self.show is not None:
            self.show(row)


def _print(row) -> None:
    what, measured, goal, met = row
    print(f"  {what:<78} {measured:>28}   goal {goal:<8} {'met' if met else 'NOT MET'}", flush=True)


def main() -> None:
    goal_rows(show=_print)


if __name__ == "__main__":
    main()
