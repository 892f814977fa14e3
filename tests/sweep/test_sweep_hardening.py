"""Sweep faults (issue 14): the grid product capped and walked lazily, a run-time estimate, a folder lock,
non-UTF-8 paths, leftovers of a dead run, and pool workers that die with their parent."""

from __future__ import annotations

import inspect
import itertools
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers_sweep import ROOT, SWEEP, count_points, problem, small

from maglev_opt.cli.main import main
from maglev_opt.sweep import Axis, SweepGrid, folder_lock, run_sweep, sweep_grid

#: Two points (the gap axis held at one value): the smallest sweep through the whole CLI.
TINY = small(2, 1, "off", 'sweep.nominal_gap_to="1 in"')


def _sets(overrides):
    return sum((["--set", s] for s in overrides), [])


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err and "fix:" in err, err
    return err


# Class 5: the product of the axes is capped before any axis is built; the grid is a generator.
@pytest.mark.parametrize("mass, gap", [(100000, 100000), (1001, 1000), (1000, 1001), (20, 50001)])
def test_a_grid_over_the_point_cap_is_refused_at_parse_time(tmp_path, capsys, mass, gap):
    code = main(["sweep", str(SWEEP), "--out", str(tmp_path / "o"), *_sets(small(mass, gap))])
    assert code == 2
    err = _one_line_error(capsys)
    assert "sweep." in err and "_points" in err and "cap" in err and f"{mass * gap:.3g}" in err
    assert not (tmp_path / "o").exists()


def test_a_grid_at_the_cap_is_walked_lazily():
    grid = sweep_grid(problem(*small(1000, 1000)))
    assert grid.size == 1_000_000
    path = grid.serpentine()
    assert inspect.isgenerator(path)
    first = list(itertools.islice(path, 2001))
    assert [p.indices for p in first[999:1002]] == [(0, 999), (1, 999), (1, 998)]
    assert inspect.isgenerator(grid.chunks(25)) and len(next(grid.chunks(25))) == 25


def _reference_serpentine(shape):
    """The list-building order the sweep has always used (resumed sweeps depend on it)."""
    order = [()]
    for n in reversed(shape):
        order = [(i, *rest) for i in range(n) for rest in (order if i % 2 == 0 else order[::-1])]
    return order


@pytest.mark.parametrize("shape", [(1,), (5,), (2, 2), (4, 3), (3, 4), (3, 3, 3), (2, 3, 4), (5, 1, 2), (2, 2, 2, 3)])
def test_the_lazy_serpentine_is_the_same_path_of_neighbours(shape):
    grid = SweepGrid(tuple(Axis(f"k{i}", tuple(float(v) for v in range(n)), "1") for i, n in enumerate(shape)))
    path = [p.indices for p in grid.serpentine()]
    assert path == _reference_serpentine(shape)
    assert sorted(p.index for p in grid.serpentine()) == list(range(grid.size))
    for a, b in zip(path, path[1:]):
        assert sum(abs(i - j) for i, j in zip(a, b)) == 1
    chunks = list(grid.chunks(4))
    assert [p.indices for c in chunks for p in c] == path and all(len(c) == 4 for c in chunks[:-1])


def test_a_large_grid_prints_its_estimated_run_time(tmp_path, monkeypatch):
    import maglev_opt.sweep._run as run

    monkeypatch.setattr(run, "LARGE_GRID", 5)
    lines = []
    result = run_sweep(problem(*small(3, 2, "off", "sweep.chunk_points=2")), tmp_path / "o", notify=lines.append, plots=False)
    assert result.computed == 6
    assert len(lines) == 1 and lines[0].startswith("estimated run time") and "for 6 points" in lines[0]
    lines.clear()
    run_sweep(problem(*small(2, 2, "off")), tmp_path / "small", notify=lines.append, plots=False)
    assert lines == []  # below the threshold: nothing to announce


# Class 6: the store's edge cases.
@pytest.mark.slow
def test_a_problem_path_that_is_not_utf8_sweeps_and_resumes(tmp_path, capsys):
    name = os.fsdecode(b"bad\xff\xfename.toml")
    path = tmp_path / name
    path.write_text(SWEEP.read_text())
    out = tmp_path / "o"
    assert main(["sweep", str(path), "--out", str(out), *_sets(TINY)]) == 0, capsys.readouterr().err
    first = capsys.readouterr()
    assert "2 computed" in first.out
    assert main(["sweep", str(path), "--out", str(out), "--resume", *_sets(TINY)]) == 0, capsys.readouterr().err
    assert "0 computed, 2 resumed" in capsys.readouterr().out
    con = sqlite3.connect(out / "sweep.sqlite")
    source = dict(con.execute("SELECT key, value FROM meta"))["source"]
    con.close()
    assert source.endswith("bad\\udcff\\udcfename.toml")  # the bytes kept, escaped


@pytest.mark.parametrize("leftover", ["empty-file", "tables-without-problem"])
def test_the_leftover_of_a_run_that_died_before_its_first_commit_does_not_block(tmp_path, capsys, leftover):
    out = tmp_path / "o"
    out.mkdir()
    db = out / "sweep.sqlite"
    if leftover == "empty-file":
        db.write_bytes(b"")
    else:
        con = sqlite3.connect(db)  # the store's tables, killed before the problem was recorded
        con.executescript("CREATE TABLE points (idx INTEGER PRIMARY KEY); CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT);")
        con.close()
    assert run_sweep(problem(*TINY), out).computed == 2  # not refused as "already holds a sweep", no --resume needed


def test_a_file_that_is_not_a_sweep_is_refused_in_one_line(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "sweep.sqlite").write_text("not a database at all")
    assert main(["sweep", str(SWEEP), "--out", str(out), "--resume", *_sets(TINY)]) == 2
    assert "sweep.sqlite" in _one_line_error(capsys)


@pytest.mark.parametrize("resume", [True, False])
def test_a_second_writer_on_a_locked_folder_exits_2(tmp_path, capsys, resume):
    out = tmp_path / "o"
    with folder_lock(out):
        code = main(["sweep", str(SWEEP), "--out", str(out), *(["--resume"] if resume else []), *_sets(TINY)])
        assert code == 2
        err = _one_line_error(capsys)
        assert "another writer holds this folder" in err and f"pid {os.getpid()}" in err
        assert not (out / "sweep.sqlite").exists()
    assert run_sweep(problem(*TINY), out).computed == 2  # released with its holder


# Class 6 and 7 with real processes: two writers, and kill -9 of a pool.
GRID = small(12, 12, "off", "sweep.chunk_points=2")
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}


def _cmd(out, *extra):
    return [sys.executable, "-m", "maglev_opt", "sweep", str(SWEEP), "--out", str(out), *_sets(GRID), *extra]


def _wait_for_points(proc, db: Path, n: int, seconds: float = 120) -> None:
    deadline = time.monotonic() + seconds
    while count_points(db) < n and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None and count_points(db) >= n, "the sweep ended or stalled before the test could act"


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has died already
    except FileNotFoundError:
        return False


@pytest.mark.slow
def test_a_second_process_on_the_same_folder_is_refused_while_the_first_goes_on(tmp_path):
    out = tmp_path / "o"
    first = subprocess.Popen(_cmd(out), cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        _wait_for_points(first, out / "sweep.sqlite", 2)
        second = subprocess.run(_cmd(out, "--resume"), cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=120)
        assert second.returncode == 2 and len(second.stderr.strip().splitlines()) == 1, second.stderr
        assert f"pid {first.pid}" in second.stderr
    finally:
        first.kill()
        first.wait()


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads the process tree from /proc")
def test_pool_workers_die_with_their_parent_after_kill_9_and_resume_completes(tmp_path):
    out = tmp_path / "o"
    parent = subprocess.Popen(_cmd(out, "--workers", "2"), cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _wait_for_points(parent, out / "sweep.sqlite", 4)
    children = set()
    for task in Path(f"/proc/{parent.pid}/task").iterdir():
        try:  # a thread that ends while its entry is read has no children to give
            children |= {int(c) for c in (task / "children").read_text().split()}
        except (FileNotFoundError, ProcessLookupError):  # gone, or going (ESRCH) while read
            pass
    assert len(children) >= 2, children  # the two pool workers (and multiprocessing's helpers)
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 15
    while any(_alive(c) for c in children) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [c for c in children if _alive(c)], "pool workers outlived their parent"
    resumed = subprocess.run(_cmd(out, "--resume"), cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    con = sqlite3.connect(out / "sweep.sqlite")
    assert con.execute("SELECT COUNT(*), COUNT(DISTINCT idx), MIN(idx), MAX(idx) FROM points").fetchone() == (144, 144, 0, 143)
    con.close()
