"""Typed exceptions shared by every layer: bad input (exit 2) and design failures (exit 1); anything else is a bug
(exit 4, :func:`save_traceback`)."""

from __future__ import annotations

from pathlib import Path

#: The exit code of an internal error (a bug, never a design failure): README, "Exit codes".
EXIT_INTERNAL = 4


def save_traceback(exc: BaseException, folder, name: str = "traceback.txt") -> Path | None:
    """Write ``exc``'s whole traceback into ``folder``/``name``: the chain of causes too, so an error in a pool worker
    brings the worker's own traceback (concurrent.futures attaches it as the cause). None if it cannot be written."""
    import traceback

    try:
        path = Path(folder) / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(traceback.format_exception(exc)))
        return path
    except OSError:
        return None


class MaglevError(Exception):
    """Base class of every error this package raises on purpose."""

    exit_code = 1


class ProblemError(MaglevError):
    """A problem file (or a --set override) is malformed.

    The message always names the file, the key and the fix, because the user
    has to be able to repair the file from that one line alone.
    """

    exit_code = 2

    def __init__(self, source: str, key: str, message: str, fix: str):
        self.source = source
        self.key = key
        self.message = message
        self.fix = fix
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {message}; fix: {fix}")

    def __reduce__(self):
        # Raised in a pool worker (a modal channel, a multistart), it crosses the pipe to the parent, whose
        # pool breaks on an exception it cannot rebuild.
        return type(self), (self.source, self.key, self.message, self.fix)


class UsageError(MaglevError):
    """The command line itself is wrong (a missing file, a bad flag value)."""

    exit_code = 2


class DesignFailure(MaglevError):
    """A design could not be produced or certified (infeasible, unstable, not certified).

    Carries the partial result so that nothing already computed is lost: the CLI
    still writes it out before exiting with code 1.
    """

    exit_code = 1

    def __init__(self, message: str, result: dict | None = None):
        self.result = result
        super().__init__(message)

    def __reduce__(self):
        return type(self), (str(self), self.result)


class OutputError(MaglevError):
    """The work was done but its files could not be written (``--out`` became unwritable, the disk filled).

    Exit 3, distinct from a design failure, so that a script can tell "no files"
    from "a bad design". The CLI prints the result as JSON on stdout instead.
    """

    exit_code = 3

    def __init__(self, message: str, result: dict | None = None):
        self.result = result
        super().__init__(message)
