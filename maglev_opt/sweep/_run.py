"""The sweep job: grid -> work units -> executor -> SQLite, then CSV and heatmaps."""

from __future__ import annotations

import json
import sqlite3
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ProblemError
from ..interrupts import folder_lock
from ..parallel import single_threaded_blas
from ..problem import Problem
from ._executors import run_units
from ._grid import SweepGrid, sweep_grid
from ._store import SweepStore, export_csv, holds_sweep


@dataclass
class SweepResult:
    """What a finished (or resumed) sweep produced; every figure SI."""

    problem: Problem
    grid: SweepGrid
    out: Path
    database: Path
    computed: int  # points evaluated by this run
    skipped: int  # points already stored (resume)
    status_counts: dict
    seconds: float
    files: list = field(default_factory=list)

    def to_dict(self) -> dict:
        from ._store import read_units

        return {
            "status": "complete" if sum(self.status_counts.values()) == self.grid.size else "incomplete",
            "problem": self.problem.name,
            "source": self.problem.source,
            "digest": self.problem.digest(),
            "grid": self.grid.to_dict(),
            "points": self.grid.size,
            "computed": self.computed,
            "skipped": self.skipped,
            "status_counts": self.status_counts,
            "seconds": self.seconds,
            "database": str(self.database),
            "files": self.files,
            "units": read_units(self.database),
        }


def run_sweep(problem: Problem, out: Path, *, executor: str = "local", workers: int = 1, scheduler: str | None = None,
              resume: bool = False, restart: bool = False, progress=None, plots=None, notify=None) -> SweepResult:
    """Run (or resume) the problem's sweep into ``out``/sweep.sqlite.

    Parameters
    ----------
    problem
        A problem with a ``[sweep]`` table (physics mode, plant from first principles).
    out
        Result directory; gets sweep.sqlite, sweep.csv, problem.toml and the heatmaps. The sweep holds the
        folder's lock (:func:`maglev_opt.interrupts.folder_lock`) while it runs: a second writer is refused.
    executor, workers, scheduler
        ``local`` (``workers`` processes; 1 = this process) or ``dask`` (the
        cluster at ``scheduler``, or a LocalCluster of ``workers`` when None).
    resume
        Skip stored points. Without it an existing result file is refused.
    restart
        Discard an existing result file instead (under the lock, so never another sweep's file).
    progress
        Called with the number of points just stored (e.g. a tqdm bar's ``update``).
    plots
        ``plots(database, grid, problem, out)`` -> file names, called at the end to draw the
        figures (``maglev_opt.report.sweep_figures.heatmaps``; rendering lives in report/).
    notify
        Called with one line of text: for a large grid, the run time estimated from the first unit.

    Raises
    ------
    ProblemError
        For a bad ``[sweep]`` table, an existing result without ``resume``, or
        a resume whose problem (file plus overrides) differs from the stored one.
    UsageError
        When another writer holds the folder.
    """
    t0 = time.perf_counter()
    grid = sweep_grid(problem)
    spec = problem.section("sweep")
    db = out / "sweep.sqlite"
    digest = problem.digest()
    with folder_lock(out):
        if restart:
            for stale in (db, db.with_name(db.name + "-wal"), db.with_name(db.name + "-shm")):
                stale.unlink(missing_ok=True)
        if holds_sweep(db):
            if not resume:
                raise ProblemError(problem.source, "", f"{db} already holds a sweep", "pass --resume to continue it, or choose another --out")
        elif db.exists():
            db.unlink()  # created by a run that died before recording its problem: nothing in it to keep
        try:
            store = SweepStore(db, grid)
        except sqlite3.DatabaseError as exc:
            raise ProblemError(problem.source, "", f"{db} is not a sweep file ({exc})", "move it away, or choose another --out") from None
        try:
            stored = store.meta()
            if stored and stored.get("digest") != digest:
                raise ProblemError(problem.source, "", f"the problem changed since the sweep in {out} began "
                                   f"(digest {digest[:12]} != stored {stored.get('digest', '?')[:12]})",
                                   "restore the problem and overrides, or run into a new --out without --resume")
            if not stored:
                store.initialise({"digest": digest, "problem": problem.name, "source": problem.source,
                                  "problem_toml": problem.to_toml(), "grid": json.dumps(grid.to_dict())})
            (out / "problem.toml").write_text(problem.to_toml())
            done = store.done()
            todo = grid.size - len(done)
            # Streamed: the units are made as the executor asks for them, never a list of the whole grid.
            units = ((problem.source, problem.document, digest, [p.indices for p in chunk], skip)
                     for chunk in grid.chunks(spec.chunk_points)
                     if len(skip := [p.index for p in chunk if p.index in done]) < len(chunk))
            computed = 0
            if todo:
                single_threaded_blas()
                started = time.perf_counter()
                for rows in run_units(units, executor=executor, workers=workers, scheduler=scheduler):
                    for row in rows:
                        store.add(row)
                    if computed == 0 and notify is not None and todo >= LARGE_GRID:
                        notify(_estimate(rows, todo, workers if executor == "local" else None, time.perf_counter() - started))
                    computed += len(rows)
                    if progress is not None:
                        progress(len(rows))
            counts = store.status_counts()
        finally:
            store.close()
        files = [export_csv(db, out / "sweep.csv").name]
        if plots:
            files += plots(db, grid, problem, out)
    return SweepResult(problem, grid, out, db, computed, len(done), counts, time.perf_counter() - t0, files)


#: Points to compute above which the run time, estimated from the first unit, is printed.
LARGE_GRID = 1000


def _estimate(rows: list[dict], todo: int, workers: int | None, seconds: float) -> str:
    """One line: the run time of the remaining points, from the first unit's wall time (workers share the grid)."""
    per_point = seconds / max(1, len(rows))
    parallel = max(1, workers or 1)
    total = per_point * todo / parallel
    hours = total / 3600
    spent = f"{hours:.1f} h" if hours >= 1 else f"{total / 60:.1f} min"
    return (f"estimated run time {spent} for {todo} points ({per_point:.2g} s a point in the first unit"
            + (f", {parallel} workers)" if workers else ")"))
