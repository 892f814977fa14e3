"""``maglev-opt`` command line: one sub-command per job, errors as one line and an exit code."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

from .. import progress
from ..errors import EXIT_INTERNAL, DesignFailure, MaglevError, OutputError, UsageError, save_traceback

#: Exit codes (README, "Exit codes"): 0 done, 1 design failure, 2 bad input, 3 the work was done but its files could
#: not be written (the JSON result is on stdout), 4 an internal error (a bug: one line, the whole traceback in
#: --out's traceback.txt, or on stderr with MAGLEV_OPT_TRACEBACK=1), 128 + the signal when a signal stopped it
#: (130 SIGINT, 143 SIGTERM).

#: Sub-commands in the order ``--help`` lists them; each module has add_parser(sub, add_problem_arguments).
COMMAND_ORDER = ("run", "analytic", "tune", "certify", "vehicle", "sweep", "keys")

#: What ``--resume`` does, in ``run --help``, ``sweep --help`` and the README alike (jobs/run.py, sweep/_run.py).
RESUME_HELP = ("continue a stopped command in its result folder (--out, default results/<name>): run keeps the stages it "
               "finished (.run-state.pickle) and its sweep stage the points already stored; sweep computes only the points "
               "not yet in sweep.sqlite; with nothing to continue it starts afresh; refused (exit 2) if the problem (file "
               "plus overrides) changed")


def _command_modules() -> list:
    """Every module of this package with ``add_parser``: a job adds its command by adding its file."""
    import importlib
    import pkgutil

    from .. import cli

    modules = []
    for info in pkgutil.iter_modules(cli.__path__):
        if info.name == "main":
            continue
        module = importlib.import_module(f"{cli.__name__}.{info.name}")
        if hasattr(module, "add_parser"):
            modules.append(module)
    rank = {name: i for i, name in enumerate(COMMAND_ORDER)}
    return sorted(modules, key=lambda m: rank.get(m.__name__.rsplit(".", 1)[1], len(rank)))


def add_problem_arguments(parser: argparse.ArgumentParser, *, default_problem: str | None = None) -> None:
    """PROBLEM, --set, --json and --out, shared by every job."""
    if default_problem is None:
        parser.add_argument("problem", metavar="PROBLEM", help="problem file (TOML)")
    else:
        parser.add_argument("problem", metavar="PROBLEM", nargs="?", default=default_problem, help=f"problem file (default {default_problem})")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help='override a problem key, e.g. --set plant.mass="3000 slug" (repeatable)')
    parser.add_argument("--json", action="store_true", help="print one JSON object (SI units) on stdout")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR", help="write summary.json and figures into DIR")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr (errors and failures still print)")


def dumps(result: dict) -> str:
    from ..results import finite  # numpy: not imported to build the parser (--help)

    return json.dumps(finite(result), indent=2, sort_keys=False)


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path`` and rename it: a reader (or a signal) never sees half a file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_summary(out_dir: Path, result: dict, problem=None) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "summary.json"
    write_atomic(path, dumps(result) + "\n")
    if problem is not None:
        (out_dir / "problem.toml").write_text(problem.to_toml())
    return path


def load_study_problem(args):
    """The problem of a study command: validated at the parse boundary, then every simulation's cost against its cap."""
    from ..jobs.costs import check_costs
    from ..problem import load_problem

    problem = load_problem(args.problem, args.overrides)
    check_costs(problem)
    return problem


def out_dir(args, problem) -> Path:
    """``--out``, else ``results/<problem name>``; a name that is not one plain folder name is bad input."""
    if args.out is not None:
        return args.out
    name = problem.name
    if not name or name in (".", "..") or "/" in name or "\\" in name or "\0" in name:
        from ..errors import ProblemError

        raise ProblemError(problem.source, "problem.name", f"{name!r} is not a folder name (results go to results/<name>/)",
                           'give a plain name such as name = "worksheet", or pass --out DIR')
    return Path("results") / name


def check_out(out: Path) -> None:
    """Refuse an output directory that cannot hold the results, then take its lock, before any work is done.

    One writer per folder: the lock (:func:`maglev_opt.interrupts.claim_folder`) is held until the command
    returns, so a second command writing the same folder exits 2 naming the holder. A folder the lock had
    to create is removed again if the command wrote nothing into it (a run refused later for bad input
    leaves nothing behind).

    Raises
    ------
    UsageError
        If ``out`` or an ancestor is a file, nothing can be created there, or another process writes there.
    """
    out = Path(out)
    base = out
    while not base.exists() and base.parent != base:
        base = base.parent
    if not base.is_dir():
        what = "exists and is not a directory" if base == out else f"cannot be created: {base} is a file"
        raise UsageError(f"--out {out}: {what}; fix: give a directory path (it is created if missing)")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".maglev-opt-", dir=base))
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write in {base} ({exc.strerror or exc.__class__.__name__}); "
                         "fix: choose a writable directory") from None
    from ..interrupts import claim_folder

    claim_folder(out)


def write_outputs(out_dir: Path, result: dict, problem=None, write_figures=None) -> None:
    """summary.json, problem.toml and figures; a failure after the work becomes :class:`OutputError` carrying the result."""
    try:
        write_summary(out_dir, result, problem)
        if write_figures is not None:
            write_figures(out_dir)
    except OSError as exc:
        raise OutputError(f"cannot write the results into {out_dir} ({exc.strerror or exc}); the JSON result is on stdout; "
                          "fix: free space or permissions there, or rerun with another --out", result) from None


def emit(args, problem, result: dict, text, write_figures=None) -> None:
    """The common ending of a study command: with --out, summary.json, problem.toml and figures; then JSON or text.

    ``text`` is called only for human output; ``write_figures(out_dir)`` only with --out.
    """
    if args.out is not None:
        write_outputs(args.out, result, problem, write_figures)
    if args.json:
        print(dumps(result))
        return
    print(text())
    if args.out is not None:
        print(f"\nwrote {args.out}/summary.json" + (" and figures (PNG, SVG)" if write_figures is not None else ""))


class OneLineParser(argparse.ArgumentParser):
    """argparse whose usage errors are one line with the fix (not the usage block), exit 2.

    Every sub-command's parser is one too (``add_subparsers(parser_class=OneLineParser)``), with its own prog, so a
    missing argument or an unknown flag of ``tune`` points at ``maglev-opt tune --help``. argparse collects a
    sub-command's unknown arguments and reports them from the top-level parser: :meth:`parse_args` hands them back
    to the sub-command's parser when they were given after the sub-command.
    """

    commands: argparse._SubParsersAction | None = None  # set by build_parser on the top-level parser
    given: tuple[str, ...] = ()  # the arguments this parser was last given

    def error(self, message: str):
        unknown = self.unknown_flags()
        if unknown and message.startswith("the following arguments are required"):
            # `tune --bogus`: the mistyped flag is the news, not the PROBLEM it left out.
            message = f"unrecognized arguments: {' '.join(unknown)}"
        print(f"{self.prog}: error: {message}; fix: see {self.prog} --help", file=sys.stderr)
        raise SystemExit(UsageError.exit_code)

    def parse_known_args(self, args=None, namespace=None):
        self.given = tuple(sys.argv[1:] if args is None else (str(a) for a in args))
        return super().parse_known_args(args, namespace)

    def unknown_flags(self) -> list[str]:
        """The arguments given that look like flags and are none of this parser's (nor an abbreviation of one)."""
        unknown = []
        for arg in self.given:
            if arg == "--":
                break
            if not arg.startswith("-") or arg == "-" or self._negative_number_matcher.match(arg):
                continue
            flag = arg.split("=", 1)[0]
            if flag in self._option_string_actions:
                continue
            if flag.startswith("--") and len([o for o in self._option_string_actions if o.startswith(flag)]) == 1:
                continue  # argparse takes a unique abbreviation
            unknown.append(arg)
        return unknown

    def parse_args(self, args=None, namespace=None):
        argv = sys.argv[1:] if args is None else [str(a) for a in args]
        parsed, extras = self.parse_known_args(argv, namespace)
        if extras:
            self._owner(argv, parsed, extras).error(f"unrecognized arguments: {' '.join(extras)}")
        return parsed

    def _owner(self, argv: list[str], parsed, extras: list[str]) -> argparse.ArgumentParser:
        """The parser the unknown ``extras`` were given to: the sub-command's when they came after its name."""
        name = getattr(parsed, self.commands.dest, None) if self.commands is not None else None
        if name not in getattr(self.commands, "choices", {}) or name not in argv:
            return self
        after = argv.index(name)
        return self.commands.choices[name] if all(argv.index(x) > after for x in extras if x in argv) else self


def package_version() -> str:
    """The installed distribution's version (importlib.metadata), as ``--version`` prints it."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("maglev-opt")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed; fix: pip install -e .)"


class _VersionAction(argparse.Action):
    """``--version``: "maglev-opt <version>" on stdout, exit 0; the metadata is read only when asked (start-up cost)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"maglev-opt {package_version()}")
        parser.exit(0)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="maglev-opt", description="Levitation-control design for an EMS maglev train.")
    parser.add_argument("--version", action=_VersionAction, help="print maglev-opt's version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=OneLineParser)
    parser.commands = sub
    for module in _command_modules():
        module.add_parser(sub, add_problem_arguments)
    return parser


def main(argv: list[str] | None = None) -> int:
    # A problem path need not be UTF-8 (it arrives with surrogate escapes): echoing it must not crash the output.
    for stream in (sys.stdout, sys.stderr):
        if hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")
    from ..interrupts import cli_signals, release_folders

    # Ctrl-C and SIGTERM end the command within a second, whatever it computes (maglev_opt.interrupts).
    with cli_signals(sys.argv[1:] if argv is None else argv):
        try:
            return _main(argv)
        finally:
            release_folders()


def _interrupted_record(out: Path, command: str) -> Callable[[str, int], None]:
    """The record a single-stage command leaves in ``out``/summary.json when a signal stops it."""
    def record(where: str, signum: int) -> None:
        import signal

        write_atomic(out / "summary.json", dumps({"status": "interrupted", "exit_code": 128 + signum, "command": command,
                                                  "stage": where or command, "signal": signal.Signals(signum).name}) + "\n")
    return record


def _main(argv: list[str] | None) -> int:
    from ..interrupts import on_interrupt, stage

    parser = build_parser()
    args = parser.parse_args(argv)
    command = getattr(args, "command", None) or "maglev-opt"
    try:
        with warnings.catch_warnings(), stage(command), contextlib.ExitStack() as scope:
            # Numerical RuntimeWarnings (overflow in an unstable loop's expm, ...) are not messages for the user:
            # every result is checked for finiteness and stability, and a failure is reported as data.
            warnings.simplefilter("ignore", RuntimeWarning)
            if getattr(args, "out", None) is not None:
                check_out(args.out)
                if command != "run":  # a run keeps its own record, stage by stage (jobs/run.py)
                    scope.enter_context(on_interrupt(_interrupted_record(args.out, command)))
            # Progress bars on stderr for work over about 2 s (maglev_opt.progress); run draws its own stage lines.
            scope.enter_context(progress.reporting(enabled=not getattr(args, "quiet", False) and command != "run"))
            return int(args.handler(args) or 0)
    except DesignFailure as exc:
        # Nothing computed is lost: the partial result goes where the full one would have.
        message = f"maglev-opt: design failure: {exc}"
        printed = False
        if exc.result is not None:
            if getattr(args, "out", None) is not None:
                try:
                    write_summary(args.out, exc.result)
                except OSError as write_exc:
                    print(dumps(exc.result))
                    printed = True
                    print(f"{message}; and cannot write {args.out} ({write_exc.strerror or write_exc}): the JSON result is on stdout",
                          file=sys.stderr)
                    return OutputError.exit_code
            if getattr(args, "json", False) and not printed:
                print(dumps(exc.result))
        print(message, file=sys.stderr)
        return exc.exit_code
    except OutputError as exc:
        if exc.result is not None:
            print(dumps(exc.result))
        print(f"maglev-opt: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except MaglevError as exc:
        print(f"maglev-opt: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:  # raised by code, not by a signal (cli_signals handles those)
        print(f"maglev-opt: interrupted during the {command} stage", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader closed stdout (maglev-opt ... | head): not an error of ours. Point stdout at devnull so the
        # interpreter's final flush does not raise again (the Python signal docs' recipe).
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as exc:  # a bug: still one line; the traceback on request
        if os.environ.get("MAGLEV_OPT_TRACEBACK"):
            raise
        import traceback

        where = traceback.extract_tb(exc.__traceback__)[-1]
        saved = save_traceback(exc, args.out) if getattr(args, "out", None) is not None else None
        shown = f"the traceback is in {saved}" if saved else "MAGLEV_OPT_TRACEBACK=1 shows the traceback"
        print(f"maglev-opt: internal error: {type(exc).__name__}: {exc} (at {Path(where.filename).name}:{where.lineno}); "
              f"fix: report it with the command line ({shown})", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
