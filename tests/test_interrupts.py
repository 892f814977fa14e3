"""Issue #24: SIGINT and SIGTERM stop every command within a second with 130 and 143, the record says so, one writer per folder.

Real signals to real processes. A small driver runs the CLI with a marker around the call the test wants to hit
(the tuner's SLSQP solve, a cvxpy/Clarabel solve, a scipy integration), so that the signal lands inside it rather than at
a guessed moment; the markers also tell whether it landed mid-call. Each test prints the measured time from the
signal to the exit (``pytest -s`` shows it); the bound asserted is 2 s so that a loaded CI machine does not flake,
the issue's figure is 1 s.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from problems import ROOT

SWEEP = ROOT / "problems" / "sweep.toml"
WORKSHEET = ROOT / "problems" / "worksheet.toml"
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
EXIT_BOUND_S = 2.0

# The small ideal-loop problem of tests/test_run_report.py: every stage of `run` in well under two minutes.
_SMALL = ['loop.coil_time_constant="0 s"', 'loop.delay="0 s"', 'loop.sensor_bandwidth="0 Hz"', 'constraints.gust_gap="0 in"',
          'constraints.coil_limit_scenarios="none"', 'constraints.phase_margin="0 deg"', 'constraints.delay_margin="0 s"',
          'limits.superconductor_ramp_rate="0 A/s"', "uncertainty.mass_min=1.0", "uncertainty.mass_max=1.0",
          "uncertainty.stiffness=0.0", "uncertainty.current_gain=0.0"]
# One start: the signals are what is tested here; the multistart in tests/test_tuning.py.
FAST = sum((["--set", item] for item in ["sweep.mass_points=2", "sweep.nominal_gap_points=2", 'sweep.tuning="closed_form"',
                                         'constraints.descent_gap="0.05 in"', "constraints.max_sensitivity=2.5", "tune.starts=1",
                                         *_SMALL]), [])

#: Runs ``maglev_opt.cli.main`` with "TEST: <call> begins/ends" on stderr around the calls named by argv[1].
DRIVER = r'''
import sys


def mark(fn, name):
    def marked(*args, **kwargs):
        # One write per line: the channels' workers and the parent share stderr (a pipe), and print's separate
        # write of the newline let another process's line land between.
        sys.stderr.write(f"TEST: {name} begins\n")
        sys.stderr.flush()
        out = fn(*args, **kwargs)
        sys.stderr.write(f"TEST: {name} ends\n")
        sys.stderr.flush()
        return out
    return marked


# A spawned process (a Dask LocalCluster's) imports this file as __mp_main__: only the real main runs the CLI.
if __name__ == "__main__":
    target = sys.argv.pop(1)
    if target == "solve":
        # The tuner's SLSQP solves (every start of a round in lockstep): maglev_opt.design.sqp.solve_many.
        import maglev_opt.design.tuning as tuning

        tuning.solve_many = mark(tuning.solve_many, "solve")
    elif target == "clarabel":
        import cvxpy

        cvxpy.Problem.solve = mark(cvxpy.Problem.solve, "clarabel")
    elif target == "integrator":
        import scipy.integrate

        scipy.integrate.solve_ivp = mark(scipy.integrate.solve_ivp, "integrator")

    from maglev_opt.cli.main import main

    sys.exit(main())
'''


class Command:
    """A CLI process whose stderr is read line by line as it comes."""

    def __init__(self, args, *, target="none", tmp_path: Path, new_session=False):
        driver = tmp_path / "driver.py"
        driver.write_text(DRIVER)
        self.proc = subprocess.Popen([sys.executable, str(driver), target, *map(str, args)], cwd=ROOT, env=ENV,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=new_session)
        self.lines: list[str] = []
        self.ended = False
        self._new = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stderr:
            with self._new:
                self.lines.append(line.rstrip("\n"))
                self._new.notify_all()
        with self._new:
            self.ended = True
            self._new.notify_all()

    def wait_for(self, text: str, count: int = 1, seconds: float = 300) -> None:
        deadline = time.monotonic() + seconds
        with self._new:
            while sum(text in line for line in self.lines) < count:
                if self.ended or time.monotonic() > deadline:
                    raise AssertionError(f"never saw {text!r} x{count}; exit {self.proc.poll()}; stderr:\n" + "\n".join(self.lines[-20:]))
                self._new.wait(0.2)

    def stop(self, signum: int, *, group: bool = False) -> tuple[int, float]:
        """Send ``signum`` (to the process group: what Ctrl-C in a terminal does) and return (exit code, seconds to exit)."""
        t0 = time.monotonic()
        if group:
            os.killpg(self.proc.pid, signum)
        else:
            self.proc.send_signal(signum)
        code = self.proc.wait(timeout=30)
        seconds = time.monotonic() - t0
        time.sleep(0.1)  # the last stderr lines
        return code, seconds

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def _report(what: str, code: int, seconds: float, lines: list[str]) -> None:
    print(f"\n{what}: exit {code} {seconds * 1e3:.0f} ms after the signal; last line: {lines[-1] if lines else ''}")


def _exit_line(lines: list[str]) -> str:
    ours = [ln for ln in lines if ln.startswith("maglev-opt: interrupted")]
    assert len(ours) == 1, lines[-10:]
    return ours[0]


def _mid_call(lines: list[str], name: str) -> bool:
    """Whether the last marked call began and did not end before the exit (the signal landed inside it)."""
    marks = [m for ln in lines for m in re.findall(f"TEST: {name} (begins|ends)", ln)]
    return bool(marks) and marks[-1] == "begins"


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def _stages(summary: dict) -> dict:
    return {name: st["status"] for name, st in summary["stages"].items()}


def _children(pid: int) -> set[int]:
    """The children of `pid`; none once it has exited (its /proc entries vanish while they are read: a race, not a
    failure)."""
    found = set()
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except (FileNotFoundError, ProcessLookupError):
        return found
    for task in tasks:
        try:
            found |= {int(c) for c in (task / "children").read_text().split()}
        except (FileNotFoundError, ProcessLookupError):  # gone, or going (ESRCH) while read
            pass
    return found


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


# ------------------------------------------------------------------------------------------------ single commands
@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_tune_stopped_inside_a_solve_exits_at_once_and_gives_no_design(tmp_path, signum):
    out = tmp_path / "o"
    cmd = Command(["tune", WORKSHEET, "--out", out, "--json"], target="solve", tmp_path=tmp_path)
    try:
        cmd.wait_for("TEST: solve begins")
        code, seconds = cmd.stop(signum)
    finally:
        cmd.kill()
    _report(f"tune, {signum.name} inside a solve", code, seconds, cmd.lines)
    assert code == 128 + signum and seconds <= EXIT_BOUND_S
    assert _mid_call(cmd.lines, "solve"), "the signal did not land inside the solve"
    assert "during the tune stage" in _exit_line(cmd.lines)
    assert cmd.proc.stdout.read() == "", "an interrupted solve printed a result"
    summary = _summary(out)
    assert summary == {"status": "interrupted", "exit_code": 128 + signum, "command": "tune", "stage": "tune", "signal": signum.name}


@pytest.mark.slow
def test_a_certificate_stopped_inside_the_lmi_solves_exits_143(tmp_path):
    out = tmp_path / "o"
    cmd = Command(["certify", WORKSHEET, "--out", out], target="clarabel", tmp_path=tmp_path)
    try:
        cmd.wait_for("TEST: clarabel begins", count=3)
        code, seconds = cmd.stop(signal.SIGTERM)
    finally:
        cmd.kill()
    _report(f"certify, SIGTERM among the Clarabel solves (mid-solve: {_mid_call(cmd.lines, 'clarabel')})", code, seconds, cmd.lines)
    assert code == 143 and seconds <= EXIT_BOUND_S
    assert "SIGTERM during the certify stage" in _exit_line(cmd.lines)
    assert _summary(out)["status"] == "interrupted"


@pytest.mark.slow
def test_a_vehicle_stopped_inside_the_nonlinear_integration_exits_130(tmp_path):
    out = tmp_path / "o"
    cmd = Command(["vehicle", WORKSHEET, "--out", out], target="integrator", tmp_path=tmp_path)
    try:
        cmd.wait_for("TEST: integrator begins")
        time.sleep(0.3)
        code, seconds = cmd.stop(signal.SIGINT, group=False)
    finally:
        cmd.kill()
    _report(f"vehicle, SIGINT in solve_ivp (mid-call: {_mid_call(cmd.lines, 'integrator')})", code, seconds, cmd.lines)
    assert code == 130 and seconds <= EXIT_BOUND_S
    assert "during the vehicle stage" in _exit_line(cmd.lines)
    assert _summary(out)["stage"] == "vehicle"


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("cc") is None or not Path("/proc/self/task").exists(), reason="needs cc and /proc")
def test_an_export_stopped_while_its_compiler_runs_kills_the_compiler(tmp_path):
    out = tmp_path / "o"
    # The decentralized closed form on 0.1 s horizons: no tuning and a short car study before the compiler starts (a
    # design failure on the limits, but a stable loop, so its C is compiled and proven).
    short = sum((["--set", f'{key}="0.1 s"'] for key in ("vehicle.horizon", "scenarios.descent.horizon", "scenarios.step.horizon",
                                                        "scenarios.gust.horizon")), [])
    cmd = Command(["export", WORKSHEET, "--design", "analytic", "--no-sweep", "--set", 'controller.structure="decentralized"', *short,
                   "--out", out], tmp_path=tmp_path, new_session=True)
    compilers: set[int] = set()
    try:
        deadline = time.monotonic() + 300
        while not compilers and time.monotonic() < deadline and cmd.proc.poll() is None:
            compilers = {pid for pid in _descendants(cmd.proc.pid) if _name(pid) in ("cc", "gcc", "cc1", "as", "collect2", "ld")}
            time.sleep(0.005)
        if not compilers:
            pytest.skip("the compiler step was not caught running (too quick here)")
        code, seconds = cmd.stop(signal.SIGINT, group=True)  # Ctrl-C: the compiler gets it too
    finally:
        cmd.kill()
    _report("export, Ctrl-C while cc runs", code, seconds, cmd.lines)
    assert code == 130 and seconds <= EXIT_BOUND_S
    assert "during the export stage" in _exit_line(cmd.lines)
    time.sleep(0.5)
    assert not [pid for pid in compilers if _alive(pid)], "the compiler outlived the command"


def _descendants(pid: int) -> set[int]:
    out, frontier = set(), {pid}
    while frontier:
        frontier = set().union(*(_children(p) for p in frontier)) - out
        out |= frontier
    return out


def _name(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/comm").read_text().strip()
    except OSError:
        return ""


# ------------------------------------------------------------------------------------------------ the sweep's pool
SWEEP_GRID = sum((["--set", s] for s in ["sweep.mass_points=12", "sweep.nominal_gap_points=12", 'sweep.tuning="off"',
                                         "sweep.chunk_points=2"]), [])


def _points(db: Path) -> int:
    try:
        con = sqlite3.connect(db)
        try:
            return con.execute("SELECT COUNT(*) FROM points").fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error:
        return 0


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads the process tree from /proc")
@pytest.mark.parametrize("signum, group", [(signal.SIGINT, True), (signal.SIGTERM, False)], ids=["ctrl-c", "sigterm"])
def test_a_sweep_with_two_workers_stops_with_its_workers_and_loses_no_point(tmp_path, signum, group):
    out = tmp_path / "o"
    db = out / "sweep.sqlite"
    args = ["sweep", SWEEP, "--out", out, "--workers", "2", *SWEEP_GRID]
    cmd = Command(args, tmp_path=tmp_path, new_session=True)
    try:
        deadline = time.monotonic() + 300
        while _points(db) < 4 and time.monotonic() < deadline and cmd.proc.poll() is None:
            time.sleep(0.05)
        workers = _children(cmd.proc.pid)
        assert len(workers) >= 2, workers
        code, seconds = cmd.stop(signum, group=group)
    finally:
        cmd.kill()
    _report(f"sweep --workers 2, {signum.name} to the {'group' if group else 'parent'}", code, seconds, cmd.lines)
    assert code == 128 + signum and seconds <= EXIT_BOUND_S
    assert "during the sweep stage" in _exit_line(cmd.lines)
    time.sleep(0.5)
    assert not [w for w in workers if _alive(w)], "pool workers outlived the sweep"
    con = sqlite3.connect(db)
    stored = con.execute("SELECT COUNT(*), COUNT(DISTINCT idx) FROM points").fetchone()
    assert con.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    con.close()
    assert stored[0] == stored[1] >= 4, "a point was lost or stored twice"
    resumed = subprocess.run([sys.executable, "-m", "maglev_opt", *map(str, args), "--resume"], cwd=ROOT, env=ENV,
                             capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    con = sqlite3.connect(db)
    assert con.execute("SELECT COUNT(*), COUNT(DISTINCT idx) FROM points").fetchone() == (144, 144)
    con.close()


LIBRARY_SWEEP = r'''
import signal
import sys

# A process started in the background of a non-interactive shell inherits SIGINT ignored, and Python then keeps it
# ignored: a library caller at a terminal has Python's own Ctrl-C handler, so the script installs it.
signal.signal(signal.SIGINT, signal.default_int_handler)
from pathlib import Path
from maglev_opt.problem import load_problem
from maglev_opt.sweep import run_sweep

problem = load_problem(sys.argv[1], sys.argv[3:])
try:
    run_sweep(problem, Path(sys.argv[2]), workers=2)
except KeyboardInterrupt:
    print("KeyboardInterrupt", file=sys.stderr, flush=True)
    sys.exit(7)
'''


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads the process tree from /proc")
def test_a_library_sweeps_ctrl_c_raises_keyboardinterrupt_and_kills_its_workers(tmp_path):
    """Outside the CLI no hard handler: run_sweep's caller gets KeyboardInterrupt, and its pool does not linger."""
    out = tmp_path / "o"
    script = tmp_path / "library_sweep.py"
    script.write_text(LIBRARY_SWEEP)
    sets = [a for a in SWEEP_GRID if a != "--set"]
    proc = subprocess.Popen([sys.executable, str(script), str(SWEEP), str(out), *sets], cwd=ROOT, env=ENV, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while _points(out / "sweep.sqlite") < 4 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        workers = _children(proc.pid)
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        code = proc.wait(timeout=30)
        seconds = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    print(f"\nlibrary run_sweep, Ctrl-C: KeyboardInterrupt, exit {code} {seconds * 1e3:.0f} ms after the signal")
    assert code == 7 and seconds <= EXIT_BOUND_S, proc.stderr.read()
    time.sleep(0.5)
    assert not [w for w in workers if _alive(w)], "pool workers outlived the interrupted sweep"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads the process tree from /proc")
def test_a_dask_sweep_stops_with_its_local_cluster(tmp_path):
    pytest.importorskip("distributed")
    out = tmp_path / "o"
    cmd = Command(["sweep", SWEEP, "--out", out, "--executor", "dask", "--workers", "2", *SWEEP_GRID], tmp_path=tmp_path,
                  new_session=True)
    try:
        deadline = time.monotonic() + 300
        while _points(out / "sweep.sqlite") < 2 and time.monotonic() < deadline and cmd.proc.poll() is None:
            time.sleep(0.05)
        cluster = _descendants(cmd.proc.pid)
        assert len(cluster) >= 2, cluster  # the nannies and their workers
        code, seconds = cmd.stop(signal.SIGTERM)
    finally:
        cmd.kill()
    _report("sweep --executor dask --workers 2, SIGTERM to the parent", code, seconds, cmd.lines)
    assert code == 143 and seconds <= EXIT_BOUND_S
    time.sleep(0.5)
    assert not [pid for pid in cluster if _alive(pid)], "Dask processes outlived the sweep"
    con = sqlite3.connect(out / "sweep.sqlite")
    assert con.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    con.close()


# ------------------------------------------------------------------------------------------------ run and --resume
#: What differs between two runs of one problem: wall-clock times, paths, and the nonlinear vehicle checks, which
#: stop at a wall-clock budget (where they stop, and so whether they pass, depends on the machine's load).
_UNSTABLE_KEYS = ("seconds", "files", "figures", "database", "computed", "skipped", "nonlinear", "failures", "not_chosen_failures")


def _comparable(tree):
    if isinstance(tree, dict):
        return {k: _comparable(v) for k, v in tree.items() if "time" not in k and k not in _UNSTABLE_KEYS}
    if isinstance(tree, list):
        return [_comparable(v) for v in tree]
    return tree


def _deterministic(summary: dict) -> dict:
    """The summary without the run's verdict and the vehicle stage's record, which follow the nonlinear checks."""
    out = _comparable(summary)
    for key in ("status", "exit_code"):
        out.pop(key)
    out["stages"].pop("vehicle")
    return out


@pytest.mark.slow
def test_run_stopped_in_three_stages_then_resumed_gives_the_uninterrupted_numbers(tmp_path):
    """SIGINT in the tune (inside a solve), SIGTERM in the certificate, SIGINT in the vehicle; --resume after each."""
    out = tmp_path / "o"
    run = ["run", SWEEP, "--out", out, *FAST]

    cmd = Command(run, target="solve", tmp_path=tmp_path)
    try:
        cmd.wait_for("TEST: solve begins")
        code, seconds = cmd.stop(signal.SIGINT)
    finally:
        cmd.kill()
    _report("run, SIGINT inside the tune's solve", code, seconds, cmd.lines)
    assert code == 130 and seconds <= EXIT_BOUND_S and "during the tune stage" in _exit_line(cmd.lines)
    s = _summary(out)
    assert s["status"] == "interrupted" and s["exit_code"] == 130
    assert _stages(s) == {"analytic": "ok", "tune": "interrupted", **{n: "not run" for n in ("robustness", "certificate", "vehicle",
                                                                                             "sweep", "export")}}
    assert "tune" not in s, "an interrupted solve is never a result"
    analytic = s["analytic"]

    cmd = Command([*run, "--resume"], target="clarabel", tmp_path=tmp_path)
    try:
        cmd.wait_for("[4/7] certificate ...")
        cmd.wait_for("TEST: clarabel begins", count=2)
        code, seconds = cmd.stop(signal.SIGTERM)
    finally:
        cmd.kill()
    _report("run --resume, SIGTERM in the certificate", code, seconds, cmd.lines)
    assert code == 143 and seconds <= EXIT_BOUND_S and "SIGTERM during the certificate stage" in _exit_line(cmd.lines)
    assert any("[1/7] analytic: ok (kept from the stopped run)" in ln for ln in cmd.lines)
    s = _summary(out)
    assert s["status"] == "interrupted" and s["exit_code"] == 143 and s["analytic"] == analytic, "the finished stage was lost"
    assert _stages(s)["tune"] == "ok" and _stages(s)["certificate"] == "interrupted" and _stages(s)["export"] == "not run"
    tune = s["tune"]

    cmd = Command([*run, "--resume"], target="integrator", tmp_path=tmp_path)
    try:
        cmd.wait_for("[5/7] vehicle ...")
        cmd.wait_for("TEST: integrator begins")
        code, seconds = cmd.stop(signal.SIGINT)
    finally:
        cmd.kill()
    _report("run --resume, SIGINT in the vehicle's integration", code, seconds, cmd.lines)
    assert code == 130 and seconds <= EXIT_BOUND_S and "during the vehicle stage" in _exit_line(cmd.lines)
    s = _summary(out)
    assert _stages(s)["certificate"] == "ok" and _stages(s)["vehicle"] == "interrupted" and s["tune"] == tune
    assert not (out / "report.html").exists(), "an interrupted run writes no report"

    done = subprocess.run([sys.executable, "-m", "maglev_opt", *map(str, run), "--resume"], cwd=ROOT, env=ENV,
                          capture_output=True, text=True, timeout=900)
    resumed = _summary(out)
    reference_out = tmp_path / "reference"
    reference = subprocess.run([sys.executable, "-m", "maglev_opt", "run", str(SWEEP), "--out", str(reference_out), *FAST],
                               cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=900)
    assert done.returncode in (0, 1) and reference.returncode in (0, 1), done.stderr + reference.stderr
    assert resumed["status"] != "interrupted" and set(_stages(resumed).values()) <= {"ok", "failed", "skipped"}
    assert _deterministic(resumed) == _deterministic(_summary(reference_out))
    assert (out / "report.html").exists()


# ------------------------------------------------------------------------------------------------ one writer per folder
@pytest.mark.slow
def test_a_second_run_into_a_folder_being_written_exits_2_before_any_work(tmp_path):
    out = tmp_path / "o"
    first = Command(["run", SWEEP, "--out", out, *FAST], tmp_path=tmp_path)
    try:
        first.wait_for("[1/7] analytic ...")
        t0 = time.monotonic()
        second = subprocess.run([sys.executable, "-m", "maglev_opt", "run", str(SWEEP), "--out", str(out), "--set", "plant.mass=5000"],
                                cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=120)
        print(f"\nsecond writer refused in {time.monotonic() - t0:.2f} s (interpreter start included)")
        assert second.returncode == 2 and len(second.stderr.strip().splitlines()) == 1, second.stderr
        assert f"pid {first.proc.pid}: maglev-opt run" in second.stderr and "[1/" not in second.stderr
        assert first.proc.poll() is None
    finally:
        first.kill()
    # A lock left by kill -9 does not block the next writer (flock dies with its holder).
    assert subprocess.run([sys.executable, "-m", "maglev_opt", "analytic", str(SWEEP), "--out", str(out), "--json"],
                          cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=120).returncode == 0


def test_the_folder_lock_names_its_holder_and_is_taken_over_when_the_holder_dies(tmp_path):
    from maglev_opt.errors import UsageError
    from maglev_opt.interrupts import LOCK_NAME, claim_folder, release_folders

    out = tmp_path / "o"
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time\nfrom maglev_opt.interrupts import cli_signals, claim_folder\n"
                               f"with cli_signals(['tune', 'x.toml']):\n    claim_folder({str(out)!r}); print('held', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(UsageError, match=f"pid {holder.pid}: maglev-opt tune x.toml"):
            claim_folder(out)
    finally:
        holder.kill()
        holder.wait()
    assert f"pid {holder.pid}" in (out / LOCK_NAME).read_text()  # the dead holder's line is left...
    claim_folder(out)  # ...and does not block
    try:
        assert f"pid {os.getpid()}" in (out / LOCK_NAME).read_text()
        claim_folder(out)  # a command's jobs share its claim
    finally:
        release_folders()


def test_a_folder_the_lock_created_is_removed_when_nothing_was_written(tmp_path):
    from maglev_opt.interrupts import claim_folder, release_folders

    out = tmp_path / "a" / "b"
    claim_folder(out)
    release_folders()
    assert not (tmp_path / "a").exists()


def test_a_library_callers_ctrl_c_is_recorded_and_raised(tmp_path, monkeypatch):
    """No hard handler outside the CLI: the run job records the KeyboardInterrupt and passes it on."""
    import maglev_opt.jobs.run as job
    from maglev_opt.problem import load_problem

    def interrupted(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(job.RunStudy, "_tune", interrupted)
    monkeypatch.setattr(job.RunStudy, "_analytic", lambda self: ("ok", ""))
    study = job.RunStudy(load_problem(WORKSHEET), tmp_path, progress=job.Progress("w", stream=open(tmp_path / "log", "w")))
    with pytest.raises(KeyboardInterrupt):
        study.run()
    s = _summary(tmp_path)
    assert s["status"] == "interrupted" and s["exit_code"] == 130
    assert _stages(s) == {"analytic": "ok", "tune": "interrupted", **{n: "not run" for n in ("robustness", "certificate", "vehicle",
                                                                                             "sweep", "export")}}
    assert s["stages"]["vehicle"]["exit_code"] is None


#: A library caller's tune, with a marker around each SLSQP solve in this process (the coarse starts run in forked
#: workers, whose solves are not marked: the signal is meant for the parent's own solve, the polish).
LIBRARY_TUNE = r'''
import os
import signal
import sys

signal.signal(signal.SIGINT, signal.default_int_handler)  # as LIBRARY_SWEEP: Python's own Ctrl-C handler

import maglev_opt.design.tuning as tuning

solve_many = tuning.solve_many


PARENT = os.getpid()


def marked(*args, **kwargs):
    if os.getpid() != PARENT:
        return solve_many(*args, **kwargs)
    print("TEST: solve begins", file=sys.stderr, flush=True)
    out = solve_many(*args, **kwargs)
    print("TEST: solve ends", file=sys.stderr, flush=True)
    return out


tuning.solve_many = marked
from maglev_opt.problem import load_problem

tuner = tuning.Tuner(load_problem(sys.argv[1], ['controller.structure="decentralized"', "tune.starts=8"]))
try:
    result = tuner.solve()
except KeyboardInterrupt:
    print("KeyboardInterrupt", flush=True)
else:
    print(f"RESULT {result.status.value}", flush=True)
'''


@pytest.mark.slow
def test_a_library_tune_interrupted_inside_a_solve_raises_and_gives_no_result(tmp_path):
    """Ctrl-C inside the tuner's SLSQP solve reaches a library caller as KeyboardInterrupt, never a "failed" or any other
    result. The signal is sent as soon as the child says a solve began; a run where it landed between solves (the
    harness's miss on a loaded machine) is tried again, up to three times."""
    script = tmp_path / "tune.py"
    script.write_text(LIBRARY_TUNE)
    for _ in range(3):
        proc = subprocess.Popen([sys.executable, str(script), str(WORKSHEET)], cwd=ROOT, env=ENV, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            for line in proc.stderr:
                if "TEST: solve begins" in line:
                    break
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=60)
        finally:
            proc.kill()
        assert out.strip() == "KeyboardInterrupt", out
        if "TEST: solve ends" not in err:  # it landed inside the solve it was sent in
            break
    assert "TEST: solve ends" not in err, "the signal did not land inside a solve: " + err[-500:]
