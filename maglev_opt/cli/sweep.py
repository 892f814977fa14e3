"""``maglev-opt sweep``: design, tune, certify and evaluate every point of the problem's [sweep] grid."""

from __future__ import annotations

import json
import sys

from ..errors import OutputError
from .main import RESUME_HELP


def add_sweep_arguments(p, prefix: str = "") -> None:
    """The executor options of a sweep (shared by ``sweep`` and ``run``, whose sweep stage takes the same)."""
    p.add_argument("--workers", type=int, default=1, metavar="N", help=prefix + "worker processes (local) or LocalCluster workers (dask); default 1")
    p.add_argument("--executor", choices=("local", "dask"), default="local", help=prefix + "local process pool or a Dask distributed cluster")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help=prefix + "Dask scheduler, e.g. tcp://HOST:PORT (default: a LocalCluster)")
    # Not prefixed: a run's --resume continues its stages too, not only its sweep stage (RESUME_HELP says both).
    p.add_argument("--resume", action="store_true", help=RESUME_HELP)


def add_parser(sub, add_problem_arguments) -> None:
    p = sub.add_parser("sweep", help="sweep plant keys (mass, gap, ...) into results/<name>/sweep.sqlite, CSV and heatmaps")
    add_problem_arguments(p)
    add_sweep_arguments(p)
    p.set_defaults(handler=run)


def run(args) -> int:
    from ..jobs.run import SweepOptions
    from ..report.sweep_figures import heatmaps
    from ..results import finite
    from ..sweep import run_sweep
    from .main import check_out, load_study_problem, out_dir

    SweepOptions(args.executor, args.workers, args.scheduler, args.resume)  # the flags checked in one place, as run does
    problem = load_study_problem(args)
    out = out_dir(args, problem)
    check_out(out)
    from .. import progress
    from ..sweep import sweep_grid

    # Points done with an ETA on stderr (after about 2 s; --quiet silences it).
    with progress.board(f"sweep {problem.name}", sweep_grid(problem).size, "pt") as bar:
        result = run_sweep(problem, out, executor=args.executor, workers=args.workers, scheduler=args.scheduler,
                           resume=args.resume, progress=bar.advance, plots=heatmaps,
                           notify=lambda line: print(f"maglev-opt sweep: {problem.name}: {line}", file=sys.stderr, flush=True))
    summary = result.to_dict()
    try:
        (out / "summary.json").write_text(json.dumps(finite(summary), indent=2) + "\n")
    except OSError as exc:  # every point is in sweep.sqlite already; the summary goes to stdout
        raise OutputError(f"cannot write {out}/summary.json ({exc.strerror or exc}); the points are in {result.database} and the "
                          "summary is on stdout; fix: free space or permissions there", summary) from None
    if args.json:
        print(json.dumps(finite(summary)))  # one line, as the issue asks of --json
    else:
        counts = ", ".join(f"{v} {k}" for k, v in summary["status_counts"].items())
        print(f"maglev-opt sweep: {problem.name}: {sum(summary['status_counts'].values())}/{result.grid.size} points ({counts}); "
              f"{result.computed} computed, {result.skipped} resumed in {result.seconds:.1f} s -> {result.database}")
    return 0
