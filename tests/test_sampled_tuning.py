"""The tuner driven against the sampled-data loop (issue #15, 2b): the bounds it tightens, its loop's verdicts, and
designs that meet every limit on the sampled loop, recomputed here from the returned gains."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from maglev_opt.design.digital_controller import digital_loop
from maglev_opt.design.sampled_tuning import (
    _tightened,
    sampled_tuning_design,
    tune_against_sampled_loop,
    tune_for_sampling,
    worst_sampled_margin,
)
from maglev_opt.results import Limit, LimitKey
from maglev_opt.vehicle import channel_set
from problems import worksheet

# The decentralized module loop on short horizons (as tests/test_export.py): one tuning in seconds.
SHORT = ('vehicle.horizon="0.1 s"', 'scenarios.gust.horizon="0.05 s"', 'scenarios.descent.horizon="0.05 s"', 'scenarios.step.horizon="0.05 s"',
         'controller.structure="decentralized"')


MS, PM, X, RADIUS = LimitKey("Ms"), LimitKey("phase_margin"), LimitKey("gap_error", "gust"), LimitKey("spectral_radius")


def _row(key, value, bound, sense="upper"):
    return Limit.check(key, value, bound, sense, "1").to_dict()


def _within(row) -> bool:
    """The limit decided here from value and bound alone, with no tolerance."""
    return row["value"] <= row["bound"] if row["sense"] == "upper" else row["value"] >= row["bound"]


# ----------------------------------------------------------------------------- the tightening rule


def test_tightening_removes_the_nlp_optimism_and_never_loosens():
    posed = {MS: Limit.check(MS, 1.99, 2.0, "upper", "1", nlp_value=1.98),
             PM: Limit.check(PM, 0.62, 0.6, "lower", "rad", nlp_value=0.62)}
    missed = [_row(MS, 2.01, 2.0), _row(PM, 0.59, 0.6, "lower")]
    scale = _tightened({}, missed, posed, backoff=1e-3)
    # upper: the NLP read 1.98 where the sampled loop reads 2.01; lower: 0.62 where it reads 0.59
    assert scale[MS] == pytest.approx((1 - 1e-3) * 1.98 / 2.01, rel=1e-14)
    assert scale[PM] == pytest.approx((1 - 1e-3) * 0.59 / 0.62, rel=1e-14)
    # the NLP's own value lies outside its new bound, so the re-solve must move the limit
    assert 1.98 > 2.0 * scale[MS] and 0.62 < 0.6 / scale[PM]
    # a ratio that no longer tightens (the NLP as pessimistic as the sampled loop): the miss itself tightens
    again = _tightened({MS: 0.9}, [_row(MS, 2.002, 2.0)], {MS: Limit.check(MS, 2.0, 2.0, "upper", "1", nlp_value=2.1)}, 1e-3)
    assert again[MS] == pytest.approx(0.9 * (1 - 1e-3) * 2.0 / 2.002, rel=1e-14) and again[MS] < 0.9
    # a limit that is met keeps its factor, a limit the NLP does not pose gets none
    kept = _tightened({MS: 0.95}, [_row(RADIUS, 1.01, 1.0)], posed, 1e-3)
    assert kept == {MS: 0.95}


def test_worst_sampled_margin_counts_an_uncomputable_violation_as_worst():
    a, b, c, d = (LimitKey("gap_error", s) for s in ("gust", "descent", "step", "combined"))
    rows = [_row(a, 0.5, 1.0), _row(b, 1.2, 1.0), _row(c, math.nan, 1.0), _row(d, 0.0, 0.0)]
    assert worst_sampled_margin(rows) == (c.label, -math.inf)
    assert worst_sampled_margin(rows[:2]) == (b.label, pytest.approx(-0.2))
    assert worst_sampled_margin([]) == (None, None)


# ----------------------------------------------------------------------------- the loop, on a stand-in tuner


@dataclass
class _Gains:
    vector: list


@dataclass
class _Status:
    value: str


@dataclass
class _Result:
    gains: _Gains | None
    status: _Status
    constraints: list
    warm_start: dict | None = None


class _StandIn:
    """A tuner whose NLP holds 'x' at its bound times the factor it is given: x = 1.0 * factor (upper bound 1)."""

    def __init__(self, status="optimal"):
        self.calls, self.status = [], status

    def result(self, factor):
        x = 1.0 * factor
        return _Result(_Gains([x, 0.0, 0.0, 0.0]), _Status(self.status), [Limit.check(X, x, 1.0, "upper", "1", nlp_value=x)],
                       {"x": [x]})

    def solve(self, *, warm_start=None, bound_scale=None):
        self.calls.append((warm_start, dict(bound_scale)))
        return self.result(bound_scale.get(X, 1.0))


def test_loop_tightens_until_the_sampled_loop_meets_the_limit():
    tuner = _StandIn()
    # the sampled loop reads 0.3 % more than the NLP
    out = tune_against_sampled_loop(tuner, tuner.result(1.0), lambda g: [_row(X, 1.003 * g[0], 1.0)], backoff=1e-3)
    assert out.status == "verified" and out.verified and out.chosen_iteration == 1
    assert [it["missed"] for it in out.iterations] == [[X.label], []]
    assert out.iterations[1]["nlp_bounds"][X.label]["nlp_bound"] == pytest.approx((1 - 1e-3) / 1.003, rel=1e-12)
    assert tuner.calls[0][0] == {"x": [1.0]}  # warm from the previous point
    assert out.limits[0]["value"] <= 1.0


def test_loop_reports_the_cap_with_the_smallest_miss_kept():
    tuner = _StandIn()
    # the sampled loop reads 1 + 0.5 / x: every tightening makes it worse, so the cap is reached
    out = tune_against_sampled_loop(tuner, tuner.result(1.0), lambda g: [_row(X, 1.0 + 0.5 / g[0], 1.0)], iterations=3)
    assert out.status == "limits_not_met" and not out.verified and len(out.iterations) == 4
    assert "cap" in out.stop_reason
    margins = [it["worst_margin_to_bound"] for it in out.iterations]
    assert out.chosen_iteration == max(range(4), key=margins.__getitem__) and out.worst[1] == max(margins) < 0


def test_loop_never_calls_a_met_limit_an_optimum_of_an_unconverged_solve():
    tuner = _StandIn(status="iteration_limit")
    out = tune_against_sampled_loop(tuner, tuner.result(1.0), lambda g: [_row(X, g[0], 2.0)])
    assert out.verified and out.status == "limits_met_not_optimal" and tuner.calls == []


def test_loop_stops_when_only_a_limit_the_nlp_does_not_pose_misses():
    tuner = _StandIn()
    out = tune_against_sampled_loop(tuner, tuner.result(1.0), lambda g: [_row(X, g[0], 2.0), _row(RADIUS, 1.01, 1.0)])
    assert out.status == "limits_not_met" and "spectral_radius" in out.stop_reason and tuner.calls == []
    none = tune_against_sampled_loop(tuner, _Result(None, _Status("failed"), []), lambda g: pytest.fail("no gains to check"))
    assert none.status == "failed" and none.gains is None and none.iterations[0]["tuner_status"] == "failed"


# ----------------------------------------------------------------------------- the real tuner


def test_bound_scale_must_not_loosen_a_limit():
    from maglev_opt.design.tuning import Tuner

    with pytest.raises(ValueError, match="bound_scale"):
        Tuner(worksheet(*SHORT)).solve(bound_scale={MS: 1.01})
    with pytest.raises(TypeError, match="LimitKey"):
        Tuner(worksheet(*SHORT)).solve(bound_scale={"Ms": 0.99})


def test_direct_discrete_tuning_meets_every_sampled_limit_at_3_khz():
    """At 3 kHz the tuner on the delay-shifted loop misses Ms on the sampled loop; tightened, it meets every limit."""
    problem = worksheet(*SHORT, 'controller.sample_rate="3 kHz"')
    (tuning,) = tune_for_sampling(problem, channel_set(problem), 3000.0)
    first, last = tuning.iterations[0], tuning.iterations[-1]
    assert first["missed"], "the first solve on the shifted loop met every sampled limit: this problem no longer tests the iteration"
    assert first["worst_margin_to_bound"] < 0 < last["worst_margin_to_bound"]
    assert tuning.status == "verified" and tuning.tuner_status == "optimal" and tuning.chosen_iteration == len(tuning.iterations) - 1
    # the NLP held each missed limit inside its bound: below it for an upper limit, above for a lower one
    for name in first["missed"]:
        held = last["nlp_bounds"][name]
        assert held["factor"] < 1 and (held["nlp_bound"] < held["bound"]) == (held["sense"] == "upper")
    # recomputed here from the returned gains, every model of the set: every limit within its bound exactly
    rows = digital_loop(problem, tuning.gains, 3000.0).limits
    assert rows == tuning.limits and len(rows) > 5
    assert all(_within(r) for r in rows if r["name"] != "spectral_radius")
    assert next(r for r in rows if r["name"] == "spectral_radius")["value"] < 1.0
    entry, note = sampled_tuning_design(problem, [tuning], 3000.0)
    assert entry["verified"] and entry["gains"] == tuning.gains and entry["iterations"] == tuning.iterations
    assert {"gains", "limits", "loop", "note", "tuner_status", "iterations", "verified"} <= set(entry) and "verified" in note


@pytest.mark.slow
def test_modal_worksheet_at_4_khz_meets_every_sampled_limit_in_every_channel():
    """problems/worksheet.toml (modal) at 4 kHz: each channel's optimum on the delay-shifted loop holds the combined
    coil at its bound, where the sampled loop reads it a little higher; tightened per channel, every channel meets
    every limit on its sampled loop (recomputed here from the gains)."""
    problem = worksheet('controller.sample_rate="4 kHz"', "tune.starts=1")
    channels = channel_set(problem).channels
    tunings = tune_for_sampling(problem, channel_set(problem), 4000.0)
    names = [ch.name for ch in channels]
    coil = LimitKey("coil_current", "combined").label
    for ch, tuning in zip(channels, tunings):
        assert tuning.status == "verified", (ch.name, tuning.stop_reason, tuning.worst)
        rows = digital_loop(problem, tuning.gains, 4000.0, channel=ch).limits
        assert rows == tuning.limits and all(_within(r) for r in rows if r["name"] != "spectral_radius")
        first = tuning.iterations[0]
        if first["missed"]:  # the shifted solve's optimum read on the sampled loop: the coil it holds at its bound
            assert coil in first["missed"]
            values = [next(r["value"] for r in it["limits"] if r["name"] == coil) for it in tuning.iterations]
            assert values[0] > 15000.0 >= values[-1]
    entry, _ = sampled_tuning_design(problem, tunings, 4000.0, names)
    assert entry["verified"] and entry["status"] == "verified" and set(entry["iterations"]) == set(names)
    assert all(r["satisfied"] for r in entry["limits"]) and {r["key"]["channel"] for r in entry["limits"]} == set(names)


# ----------------------------------------------------------------------------- which design the C is


def _designs(discretized_ok: bool, tuned: bool | None) -> dict:
    out = {"discretized": {"limits": [_row(MS, 1.9 if discretized_ok else 2.1, 2.0)]}}
    if tuned is not None:
        out["tuned_for_sampling"] = {"verified": tuned, "limits": [_row(MS, 1.99 if tuned else 2.01, 2.0)]}
    return out


def test_the_c_is_the_tuned_design_only_when_it_holds_and_the_discretized_one_does_not():
    from maglev_opt.jobs.export import exported_design

    assert exported_design(_designs(True, True))[0] == "discretized"  # the design asked for, when it holds
    assert exported_design(_designs(False, True))[0] == "tuned_for_sampling"
    which, why = exported_design(_designs(False, False))
    assert which == "discretized" and "misses Ms" in why and "no design tuned for sampling meets" in why
    assert "--keep-discretized" in exported_design(_designs(False, None))[1]


@pytest.mark.slow
def test_export_with_retune_writes_the_c_of_the_design_that_meets_every_limit(tmp_path, monkeypatch):
    """At 3 kHz the discretized module-loop tuning breaks Ms on the sampled loop; by default the C is then the design
    tuned for sampling, every limit of the exported law is met (recomputed here) and the host proof runs on that law.
    The output directory is relative (as `make results` gives it): the compilers, which run elsewhere, must still find
    the C. (The module loop's own tuning: with the vehicle modes, `--design tuned`, this short problem has no feasible
    design.)"""
    import json
    from pathlib import Path

    from maglev_opt.design.tuning import Tuner
    from maglev_opt.jobs.export import export_study

    problem = worksheet(*SHORT, 'controller.sample_rate="3 kHz"')
    tuned = Tuner(problem).solve()
    assert tuned.ok
    monkeypatch.chdir(tmp_path)
    result = export_study(problem, channel_set(problem).with_gains([tuned.gains.vector], "tuned"), Path("relative") / "export", sweep=False)
    tmp_path = tmp_path / "relative" / "export"
    discretized = result.designs["discretized"]["limits"]
    assert not all(_within(r) for r in discretized), "the discretized design meets every limit at 3 kHz: nothing to retune"
    tuned = result.designs["tuned_for_sampling"]
    assert result.exported == "tuned_for_sampling" and tuned["verified"]
    assert result.gains == tuned["gains"] and [result.law[k] for k in ("Ka", "Kv")] == tuned["gains"][:2]
    rows = digital_loop(problem, result.gains, 3000.0).limits
    loop_rows = [r for r in result.limits if "car_model" not in r]  # the rest are the car's per-module rows
    assert rows == loop_rows and all(_within(r) for r in rows if r["name"] != "spectral_radius")
    # The law flown on the car, linear and nonlinear, every module: its rows are in the verdict, whatever they say (the
    # module loop's optimum, at its coil bound, saturates on the nonlinear car when the step passes under it: the NLP
    # holds the module loop's limits, and only the car shows what the coupled, saturating magnets do).
    car_rows = [r for r in result.limits if "car_model" in r]
    assert {r["car_model"] for r in car_rows} == {"linear", "nonlinear"}
    assert all(r["satisfied"] for r in car_rows if r["car_model"] == "linear")
    assert result.host["status"] == "passed"
    # What fails, if anything, is the nonlinear car only, and the verdict says so (never "ok" with a row missed).
    failing = [r for r in result.limits if not r["satisfied"]]
    assert all(r.get("car_model") == "nonlinear" for r in failing), [r["name"] for r in failing]
    assert result.status == ("limits_not_met" if failing else "ok")
    stored = json.loads((tmp_path / "controller.json").read_text())
    assert stored["exported"] == "tuned_for_sampling" and stored["gains"] == tuned["gains"]
    assert "tuned for sampling" in (tmp_path / "README.md").read_text().splitlines()[0]
