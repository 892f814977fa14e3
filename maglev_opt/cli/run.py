"""``maglev-opt run``: the whole design study of one problem into results/<name>/, with report.html."""

from __future__ import annotations

import io
from pathlib import Path

from ..display import table
from ..errors import OutputError
from .sweep import add_sweep_arguments

# The study and its figures are imported in the handler: building the parser (--help) imports no numerics.

DEFAULT_PROBLEM = "problems/worksheet.toml"


def add_parser(sub, add_problem_arguments) -> None:
    p = sub.add_parser("run", help="the whole study: closed form, tuning, robustness, certificates, vehicle, sweep; report.html "
                       "(--resume: continue a stopped run; see run --help)")
    add_problem_arguments(p, default_problem=DEFAULT_PROBLEM)
    add_sweep_arguments(p, prefix="sweep stage: ")
    p.set_defaults(handler=run)


def closing_summary(summary_json: Path) -> str:
    """The report's first screen as text (verdict, gains, binding limits, vehicle, largest sensitivity), read from the
    run's summary.json as the page is, so the terminal says what the page says."""
    import json

    from ..report.html import answer_text

    return answer_text(json.loads(summary_json.read_text()))


def run(args) -> int:
    from ..jobs.run import Progress, SweepOptions
    from ..report.run_figures import run_driver
    from .main import check_out, dumps, load_study_problem, out_dir

    options = SweepOptions(args.executor, args.workers, args.scheduler, args.resume)  # checked before the long stages
    problem = load_study_problem(args)
    out = out_dir(args, problem)
    check_out(out)
    quiet = Progress(problem.name, io.StringIO()) if args.quiet else None  # the stage lines kept from the terminal
    study = run_driver(problem, out, sweep=options, progress=quiet)
    try:
        result = study.run()
    except OSError as exc:  # the directory became unwritable mid-run: what the stages computed goes to stdout
        raise OutputError(f"cannot write the results into {out} ({exc.strerror or exc}); the JSON summary of the stages "
                          "done is on stdout; fix: free space or permissions there, or rerun with another --out", study.result.to_dict()) from None
    if args.json:
        print(dumps(result.to_dict()))
    else:
        rows = [(name, f"{st.status} ({st.seconds:.1f} s)" + (f": {st.message}" if st.message else ""))
                for name, st in result.stages.items()]
        print(f"maglev-opt run: {problem.name} ({problem.mode} mode): {result.status} in {result.seconds:.1f} s")
        print(table(rows, "Stages"))
        print("\n" + closing_summary(out / "summary.json"))
        print(f"\nwrote {out}/report.html, summary.json, problem.toml and figures/\nreport: {out / 'report.html'}")
    return int(result.exit_code)
