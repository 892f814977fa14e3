"""The run's typed result (issue #11): designs, per-design records, the verdict, and a driver that computes without drawing."""

from __future__ import annotations

import json

import pytest

from maglev_opt.jobs.run_result import STAGES, DesignCertificate, DesignRobustness, RunVerdict, StageRecord
from maglev_opt.problem import load_problem
from maglev_opt.vehicle import channel_set
from problems import ROOT

WORKSHEET = ROOT / "problems" / "worksheet.toml"


def test_a_design_has_one_gain_row_per_channel():
    modal = channel_set(load_problem(WORKSHEET))
    d = modal.with_gains([[1, 2, 3, 4], [5, 6, 7, 8], [1, 1, 1, 1], [2, 2, 2, 2]], "tuned")
    assert d.names == ("heave", "sway", "pitch", "yaw") and d.gains[1] == (5.0, 6.0, 7.0, 8.0) and d.design == "tuned"
    assert d.gains_dict()["sway"] == {"Ka": 5.0, "Kv": 6.0, "Ki": 7.0, "Kf": 8.0}
    single = channel_set(load_problem(WORKSHEET), structure="decentralized").with_gains([[1, 2, 3, 4]], "analytic")
    assert single.names == ("module",) and single.gains_dict() == {"Ka": 1.0, "Kv": 2.0, "Ki": 3.0, "Kf": 4.0}
    assert single.loop_gains == [[1.0, 2.0, 3.0, 4.0]] * 12 and single.loop_names == tuple(str(i) for i in range(1, 13))
    with pytest.raises(ValueError, match="one \\[Ka, Kv, Ki, Kf\\] per channel"):
        modal.with_gains([[1, 2, 3, 4]], "tuned")


def test_a_modal_certificate_is_certified_only_when_every_channel_is():
    good = {"certified": True, "status": "certified", "decay_rate": 2.0}
    slow = {"certified": True, "status": "certified", "decay_rate": 0.5}
    bad = {"certified": False, "status": "not_certified", "decay_rate": None}
    both = DesignCertificate({"tuned (heave)": good, "tuned (yaw)": slow}).to_dict()
    assert both["certified"] and both["decay_rate"] == 0.5 and set(both["channels"]) == {"tuned (heave)", "tuned (yaw)"}
    one_fails = DesignCertificate({"tuned (heave)": good, "tuned (yaw)": bad})
    assert not one_fails.certified and one_fails.status == "not_certified" and one_fails.to_dict()["decay_rate"] is None
    # a single loop's certificate is that loop's, unchanged
    assert DesignCertificate({"analytic": bad}, "analytic").to_dict() is bad


def test_design_robustness_puts_the_lead_loop_on_top_and_flags_any_unstable_channel():
    class M:
        def __init__(self, status, ms):
            self.status, self.ms = status, ms

        def to_dict(self):
            return {"status": self.status, "Ms": self.ms}

    r = DesignRobustness({"tuned (heave)": M("evaluated", 1.5), "tuned (yaw)": M("unstable", None)}, "tuned (heave)", "heave")
    d = r.to_dict()
    assert d["Ms"] == 1.5 and d["channel"] == "heave" and d["channels"]["tuned (yaw)"]["status"] == "unstable"
    assert r.unstable
    assert DesignRobustness({"analytic": M("evaluated", 1.4)}, "analytic").to_dict() == {"status": "evaluated", "Ms": 1.4}


def test_the_verdict_is_the_worst_stage_and_interrupted_when_a_stage_is_missing():
    ok = {name: StageRecord("ok", "", 0) for name in STAGES}
    assert RunVerdict.of(ok) == RunVerdict("verified", 0, True)
    failed = dict(ok, vehicle=StageRecord("failed", "x", 1))
    assert RunVerdict.of(failed) == RunVerdict("design_failure", 1, True)
    bad_input = dict(ok, sweep=StageRecord("failed", "x", 2))
    assert RunVerdict.of(bad_input).exit_code == 2
    partial = {name: ok[name] for name in STAGES[:3]}
    assert RunVerdict.of(partial) == RunVerdict("interrupted", 1, False)


def test_the_run_job_computes_without_drawing(tmp_path):
    """Without the report's writers the driver writes summary.json (its typed result's rendering) and no figure."""
    import maglev_opt.jobs.run as job
    from maglev_opt.problem import load_problem

    study = job.RunStudy(load_problem(WORKSHEET), tmp_path, progress=job.Progress("w", stream=open(tmp_path / "log", "w")),
                         settings=job.RunSettings(stages=("analytic",)))
    result = study.run()
    assert result.status == "interrupted" and result.analytic is not None and result.figures == []
    stored = json.loads((tmp_path / "summary.json").read_text())
    assert stored["analytic"]["gains"]["Ka"] == pytest.approx(result.analytic.design.gains.Ka, rel=1e-15)
    assert stored["stages"]["analytic"]["status"] == "ok"
    assert not (tmp_path / "figures").exists() and not (tmp_path / "report.html").exists()


@pytest.mark.parametrize("background", [True, False])
def test_a_drawing_that_raises_makes_its_stage_an_error_and_keeps_the_numbers(tmp_path, background):
    """Drawn beside the next stage (a forked process) or in this one, a drawing that raises is the stage's error
    (exit 4, its traceback in a file); the stage's numbers and the other stages' figures stay."""
    import maglev_opt.jobs.run as job
    from maglev_opt.jobs.run_result import FigureRecord

    def drawings(stage, result, folder):
        def draw():
            if stage == "analytic":
                raise RuntimeError("the pole-zero map has no axes")
            return [FigureRecord(stage, stage, "drawn", {})]
        return [draw]

    study = job.RunStudy(load_problem(WORKSHEET), tmp_path, progress=job.Progress("w", stream=open(tmp_path / "log", "w")),
                         figures=drawings, settings=job.RunSettings(stages=("analytic", "robustness"), figures_in_background=background))
    result = study.run()
    analytic = result.stages["analytic"]
    assert analytic.status == "error" and analytic.exit_code == 4
    assert "the pole-zero map has no axes" in analytic.message and "traceback-analytic-figures.txt" in analytic.message
    assert "the pole-zero map has no axes" in (tmp_path / "traceback-analytic-figures.txt").read_text()
    assert result.analytic is not None and result.stages["robustness"].status == "ok"
    assert [f.stage for f in result.figures] == ["robustness"]
    assert json.loads((tmp_path / "summary.json").read_text())["stages"]["analytic"]["status"] == "error"
