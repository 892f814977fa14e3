"""Progress on stderr for work that runs longer than about 2 s: one tqdm bar per job, fed from any process of it.

A tune runs its channels, and a channel its multistart, in forked pool workers (:mod:`maglev_opt.parallel`). A
worker cannot draw on the parent's bar, so it sends each event down a pipe that the fork gave it; a thread of the
parent reads the pipe and draws. The bar appears only once the job has run for ``delay`` seconds (tqdm's own
``delay``): a warm tune in a notebook prints nothing.

The CLI switches progress on for a command (:func:`reporting`) unless ``--quiet``; a library call reports nothing
unless its caller asks for it the same way.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import sys
import threading
import time

#: Seconds before a bar appears.
DELAY = 2.0

_ENABLED: dict = {"stream": None}
_BOARD: Board | None = None


@contextlib.contextmanager
def reporting(stream=None, *, enabled: bool = True):
    """Within the block, jobs that take long draw their progress on ``stream`` (default stderr)."""
    before = _ENABLED["stream"]
    _ENABLED["stream"] = (stream or sys.stderr) if enabled else None
    try:
        yield
    finally:
        _ENABLED["stream"] = before


def enabled() -> bool:
    return _ENABLED["stream"] is not None


class Board:
    """A tqdm bar over ``total`` items (a tune's channels, a sweep's points), its text the latest event of each item.

    ``event(item, text)`` and ``finished(item, text)`` may be called from the process that made the board or from any
    process forked from it while the board is open.
    """

    def __init__(self, desc: str, total: int, unit: str, stream):
        from tqdm import tqdm

        tqdm.monitor_interval = 0  # no monitor thread: the pools fork
        self._pid = os.getpid()
        tty = hasattr(stream, "isatty") and stream.isatty()
        # Off a terminal (a CI log) a redraw is a new line: one every 10 s.
        self._bar = tqdm(total=total, desc=desc, unit=unit, file=stream, delay=DELAY, leave=False, dynamic_ncols=True,
                         mininterval=0.2 if tty else 10.0)
        self._started = time.monotonic()
        self._drawn = 0.0
        self._every = 0.2 if tty else 10.0
        self._lines: dict[str, str] = {}
        self._lock = threading.Lock()
        self._queue = multiprocessing.get_context("fork").SimpleQueue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    # -- any process
    def event(self, item: str, text: str) -> None:
        self._send((item, text, False))

    def finished(self, item: str, text: str = "done") -> None:
        self._send((item, text, True))

    def advance(self, count: int = 1) -> None:
        """``count`` more items done, none of them named (a sweep's stored points)."""
        for _ in range(int(count)):
            self._send(("", "", True))

    def _send(self, message) -> None:
        if os.getpid() == self._pid:
            self._draw(*message)
        else:
            self._queue.put(message)

    # -- the parent
    def _read(self) -> None:
        while True:
            message = self._queue.get()
            if message is None:
                return
            self._draw(*message)

    def _draw(self, item: str, text: str, finished: bool) -> None:
        with self._lock:
            if item:
                self._lines[item] = text
            if finished:
                self._bar.update(1)
                self._lines.pop(item, None)
            shown = "; ".join(f"{k}: {v}" for k, v in self._lines.items())
            now = time.monotonic()
            # Nothing before the bar's delay, and at most one redraw per interval (tqdm's own update obeys both).
            due = now - self._started >= DELAY and now - self._drawn >= self._every
            self._bar.set_postfix_str(shown[:160], refresh=due)
            if due:
                self._drawn = now

    def close(self) -> None:
        if os.getpid() != self._pid:
            return
        self._queue.put(None)
        self._reader.join(timeout=5.0)
        self._bar.close()


class _Silent:
    def event(self, item: str, text: str) -> None:
        pass

    def finished(self, item: str, text: str = "done") -> None:
        pass

    def advance(self, count: int = 1) -> None:
        pass


class _Inner:
    """A job inside another's (a tune inside a run's stage): its events on the outer bar, its items not counted."""

    def __init__(self, outer: Board):
        self.outer = outer

    def event(self, item: str, text: str) -> None:
        self.outer.event(item, text)

    def finished(self, item: str, text: str = "done") -> None:
        self.outer.event(item, text)

    def advance(self, count: int = 1) -> None:
        pass


@contextlib.contextmanager
def board(desc: str, total: int, unit: str):
    """The job's progress board: a :class:`Board` where progress is on; inside an enclosing job's board (in its
    process or a worker it forked) that one's events; in any other pool worker (a sweep's) a silent one."""
    global _BOARD
    from .parallel import in_worker

    if _BOARD is not None:
        yield _Inner(_BOARD)
        return
    stream = _ENABLED["stream"]
    if stream is None or in_worker():
        yield _Silent()
        return
    _BOARD = Board(desc, total, unit, stream)
    try:
        yield _BOARD
    finally:
        _BOARD.close()
        _BOARD = None
