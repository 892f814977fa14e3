"""Each stage's figures drawn beside the stages after it: in forked processes where the platform forks, else in turn.

A run's stages compute on one core and matplotlib draws on one core; on this 2-core class of machine the figures of
one stage and the computation of the next overlap (measured on ``make run``: drawing was 26 s of a 65 s study).
A stage's drawing forks when the stage ends, so it draws from the memory of that moment (copy on write: nothing is
pickled on the way in), waits for its turn (:data:`DRAWING_AT_ONCE`) and sends back only the
:class:`~maglev_opt.jobs.run_result.FigureRecord` s it wrote, or its error. What it draws is exactly what the same
call draws in-process: one drawing function, two places to run it.

Failures are data, as in-process: a drawing that raises marks its stage an error (exit 4, the traceback in a file)
when it is collected; the other stages and every number computed stay.
"""

from __future__ import annotations

import multiprocessing
import os
import traceback
from dataclasses import dataclass, field

from ..parallel import die_with_parent

__all__ = ["DrawingFailed", "FigureJobs"]

#: Drawings at once while the run computes: the parent on one core, the drawing on the other. When the run has
#: computed everything and only waits for its figures (:meth:`FigureJobs.collect` blocking), a second one may draw.
DRAWING_AT_ONCE = 1


class DrawingFailed(Exception):
    """A stage's drawing raised in the forked child: its type, message and traceback, carried back as text."""

    def __init__(self, kind: str, message: str, trace: str):
        super().__init__(f"{kind}: {message}")
        self.kind, self.trace = kind, trace


def _child(drawing, conn, turn, parent: int) -> None:
    # Dies with the run, even by kill -9: a drawing outliving its run would hold the run's folder lock (the
    # descriptor is inherited) and write into a folder nobody reads. Ctrl-C is the parent's to handle (it stops us).
    die_with_parent(parent)
    try:
        with turn:
            records = drawing()
        conn.send(("ok", records))
    except BaseException as exc:  # noqa: BLE001 - everything goes back to the parent as data
        conn.send(("error", type(exc).__name__, str(exc), traceback.format_exc()))
    finally:
        conn.close()


@dataclass
class _Job:
    order: int  # submission order: the order the stages ran in
    stage: str
    process: object
    conn: object


@dataclass
class FigureJobs:
    """``submit`` a stage's drawings, ``collect`` their records (in submission order) or their failures, by stage.

    ``background`` False (or no ``fork`` on the platform) draws at ``submit``, in this process.
    """

    background: bool = True
    _jobs: list = field(default_factory=list)
    _done: list = field(default_factory=list)  # (order, stage, records or the exception)
    _submitted: int = 0
    _idle: bool = False  # the parent only waits: a second drawing may run

    def __post_init__(self):
        self.background = self.background and "fork" in multiprocessing.get_all_start_methods() and os.name == "posix"
        self._turn = multiprocessing.get_context("fork").Semaphore(DRAWING_AT_ONCE) if self.background else None

    def submit(self, stage: str, drawings) -> None:
        """Draw ``drawings`` (calls with no arguments, each returning its records) of ``stage``."""
        for drawing in drawings:
            order, self._submitted = self._submitted, self._submitted + 1
            if not self.background:
                try:
                    self._done.append((order, stage, drawing()))
                except Exception as exc:  # noqa: BLE001 - the stage is marked an error when collected
                    self._done.append((order, stage, exc))
                continue
            context = multiprocessing.get_context("fork")
            receive, send = context.Pipe(duplex=False)
            process = context.Process(target=_child, args=(drawing, send, self._turn, os.getpid()), daemon=True)
            process.start()
            send.close()
            self._jobs.append(_Job(order, stage, process, receive))

    @property
    def pending(self) -> tuple[str, ...]:
        """The stages whose drawing has not been collected."""
        return tuple(dict.fromkeys(job.stage for job in self._jobs))

    def _reap(self, block: bool) -> None:
        kept = []
        for k, job in enumerate(self._jobs):
            if not block and not job.conn.poll():  # collected in stage order: this one and every later one wait
                kept = self._jobs[k:]
                break
            try:
                message = job.conn.recv()
            except EOFError:  # the child died without a word (killed, or out of memory)
                job.process.join()
                message = ("error", "DrawingDied", f"the figure process exited with code {job.process.exitcode}", "")
            job.process.join()
            job.conn.close()
            outcome = message[1] if message[0] == "ok" else DrawingFailed(*message[1:])
            self._done.append((job.order, job.stage, outcome))
        self._jobs = kept

    def collect(self, block: bool = True) -> list:
        """The finished drawings as (stage, records or the exception), in the order submitted (whatever order their
        children finished in); forgets them. ``block`` waits for every drawing: the caller has nothing left to compute,
        so a second drawing may run beside the first."""
        if block and self._jobs and not self._idle:
            self._idle = True
            self._turn.release()
        self._reap(block)
        done, self._done = sorted(self._done, key=lambda item: item[0]), []
        return [(stage, outcome) for _, stage, outcome in done]

    def stop(self) -> None:
        """Stop every child still drawing (an interrupted run keeps no half-drawn stage)."""
        for job in self._jobs:
            if job.process.is_alive():
                job.process.terminate()
            job.process.join()
            job.conn.close()
        self._jobs = []
