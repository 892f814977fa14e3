"""Each stage's figures drawn beside the next stages (jobs.figure_jobs): the same records as in-process, in stage order
whatever order the drawings finish in, and a drawing that raises is data (its stage an error), never a lost run."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from maglev_opt.jobs.figure_jobs import DrawingFailed, FigureJobs


def _drawing(folder: Path, name: str, delay: float = 0.0):
    def draw():
        time.sleep(delay)
        path = folder / f"{name}.txt"
        path.write_text(f"{name} drawn by process {os.getpid()}")
        return [name]
    return draw


def _broken():
    raise ValueError("no such axis")


@pytest.mark.parametrize("background", [True, False])
def test_records_come_back_in_stage_order(tmp_path, background):
    jobs = FigureJobs(background=background)
    # the first stage's drawing is the slowest: it finishes last, and is still collected first
    jobs.submit("tune", [_drawing(tmp_path, "tune", 0.3)])
    jobs.submit("vehicle", [_drawing(tmp_path, "analytic", 0.0), _drawing(tmp_path, "tuned", 0.1)])
    done = jobs.collect(block=True)
    assert done == [("tune", ["tune"]), ("vehicle", ["analytic"]), ("vehicle", ["tuned"])]
    assert jobs.pending == ()
    drawn_by = {p.stem: int(p.read_text().rsplit(" ", 1)[1]) for p in tmp_path.glob("*.txt")}
    assert set(drawn_by) == {"tune", "analytic", "tuned"}
    # in the background every drawing is its own forked process; in-process they are this one
    assert (os.getpid() not in drawn_by.values()) if jobs.background else set(drawn_by.values()) == {os.getpid()}


def test_a_drawing_that_raises_comes_back_as_its_stages_failure(tmp_path):
    jobs = FigureJobs(background=True)
    jobs.submit("robustness", [_broken])
    jobs.submit("vehicle", [_drawing(tmp_path, "analytic")])
    (stage, failure), (later, records) = jobs.collect(block=True)
    assert stage == "robustness" and isinstance(failure, DrawingFailed)
    assert str(failure) == "ValueError: no such axis" and "_broken" in failure.trace
    assert (later, records) == ("vehicle", ["analytic"])


def test_a_non_blocking_collect_waits_for_the_stages_before(tmp_path):
    jobs = FigureJobs(background=True)
    jobs.submit("analytic", [_drawing(tmp_path, "analytic", 0.5)])
    jobs.submit("tune", [_drawing(tmp_path, "tune")])
    time.sleep(0.2)
    assert jobs.collect(block=False) == []  # tune may be drawn, but analytic (before it) is not: nothing yet
    assert jobs.pending == ("analytic", "tune")
    assert [stage for stage, _ in jobs.collect(block=True)] == ["analytic", "tune"]
