"""Library conventions (issue #31, item 6): responses share a plot and are compared in display units; limits are a
DataFrame in display units (the phase margin in degrees, the model by name) or in SI."""

from __future__ import annotations

import dataclasses
import math
import pickle
import sys

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import maglev_opt as mo  # noqa: E402
from maglev_opt.report import figures  # noqa: E402
from maglev_opt.results import (  # noqa: E402
    DEFAULT_DISPLAY,
    Limit,
    LimitKey,
    LimitList,
    display_scale,
    limits_dataframe,
    model_name,
)
from problems import INCH, KA_TURN, ROOT, WORKSHEET  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"
#: A new figure for the library is the report's to make (matplotlib only in report/, tests/test_imports.py).
needs_response_axes = pytest.mark.skipif(not hasattr(figures, "response_axes"),
                                         reason="maglev_opt/report/figures.py has no response_axes(count) yet")
KEY_FIELDS = ("kind", "scenario", "channel", "model", "module", "variable", "car")  # LimitKey's


@pytest.fixture(scope="module")
def problem():
    """The worksheet's module loop (display: in, kA_turn), with phase- and delay-margin limits to read back."""
    return mo.load_problem(WORKSHEET, controller__structure="decentralized", constraints__phase_margin="30 deg",
                           constraints__delay_margin="1 ms")


@pytest.fixture(scope="module")
def two(problem):
    """The closed form at 10 Hz and at 8 Hz, in the gust: two designs to put on one plot."""
    fast = mo.simulate(problem, "analytic", "gust", samples_per_second=200.0)
    slow = mo.simulate(problem.with_(spec__bandwidth="8 Hz"), "analytic", "gust", samples_per_second=200.0)
    assert not np.allclose(fast.gap_error, slow.gap_error)
    return fast, slow


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


# --------------------------------------------------------------------------- Response.plot(ax=...)


def test_two_responses_share_one_axes_in_display_units(two):
    fast, slow = two
    fig, ax = plt.subplots()
    assert fast.plot(ax=ax, label="10 Hz") is ax
    assert slow.plot(ax=ax, label="8 Hz") is ax
    lines = ax.get_lines()
    assert [line.get_label() for line in lines] == ["10 Hz", "8 Hz"]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["10 Hz", "8 Hz"]
    for line, r in zip(lines, two):
        np.testing.assert_allclose(line.get_xdata(), r.t)
        np.testing.assert_allclose(line.get_ydata(), r.gap_error / INCH, rtol=1e-12)  # display.length = "in"
    assert ax.get_ylabel() == "gap error [in]" and ax.get_xlabel() == "time [s]"


def test_plot_into_an_array_of_axes_draws_gap_and_coil(two, tmp_path):
    fast, _ = two
    fig, axes = plt.subplots(2, 1)
    assert fast.plot(tmp_path / "two.png", ax=axes, title="mine") is axes
    assert (tmp_path / "two.png").read_bytes()[:8] == PNG
    (gap,), (coil,) = axes[0].get_lines(), axes[1].get_lines()
    assert gap.get_label() == "analytic"  # the design, unless label= says otherwise
    np.testing.assert_allclose(gap.get_ydata(), fast.gap_error / INCH, rtol=1e-12)
    np.testing.assert_allclose(coil.get_ydata(), fast.coil_ampere_turns / KA_TURN, rtol=1e-12)
    assert [a.get_ylabel() for a in axes] == ["gap error [in]", "coil [kA_turn]"] and axes[0].get_title() == "mine"


def test_plot_draws_the_signals_asked_for(two):
    fast, _ = two
    fig, ax = plt.subplots()
    fast.plot(ax=ax, signals="Fd")
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), fast.Fd * display_scale("N", fast.problem)[0])
    assert ax.get_ylabel() == "disturbance force [lbf]"
    with pytest.raises(ValueError, match="give one signal per Axes"):
        fast.plot(ax=plt.subplots(2)[1], signals="gap_error")
    with pytest.raises(ValueError, match="'gap' is not a signal"):
        fast.plot(ax=ax, signals="gap")  # the linear loop has no absolute gap


@needs_response_axes
def test_plot_of_signals_without_axes_makes_a_figure(two):
    fast, _ = two
    fig = fast.plot(signals=("gap_error", "acceleration"))  # a new figure, one Axes per signal
    assert [a.get_ylabel() for a in fig.axes] == ["gap error [in]", "acceleration [m/s^2]"]
    np.testing.assert_allclose(fig.axes[1].get_lines()[0].get_ydata(), fast.acceleration)  # no display unit: SI


def test_plot_without_axes_is_the_report_figure_with_the_label(two):
    fig = two[0].plot(label="closed form")
    assert "closed form" in [t.get_text() for t in fig.axes[0].get_legend().get_texts()]


# --------------------------------------------------------------------------- mo.compare


@needs_response_axes
def test_compare_overlays_a_dict_of_responses(two, tmp_path):
    fast, slow = two
    fig = mo.compare({"10 Hz": fast, "8 Hz": slow}, path=tmp_path / "compare.png")
    assert (tmp_path / "compare.png").read_bytes()[:8] == PNG
    gap, coil = fig.axes
    assert [line.get_label() for line in gap.get_lines()] == ["10 Hz", "8 Hz"]
    for line, r in zip(gap.get_lines(), two):
        np.testing.assert_allclose(line.get_ydata(), r.gap_error / INCH, rtol=1e-12)
    for line, r in zip(coil.get_lines(), two):
        np.testing.assert_allclose(line.get_ydata(), r.coil_ampere_turns / KA_TURN, rtol=1e-12)
    assert gap.get_ylabel() == "gap error [in]" and coil.get_ylabel() == "coil [kA_turn]"
    assert gap.get_shared_x_axes().joined(gap, coil)
    assert fig.get_suptitle() == "worksheet: analytic, module channel, gust, linear loop"


@needs_response_axes
def test_compare_labels_a_list_by_what_tells_it_apart(problem, two):
    fast, slow = two
    step = mo.simulate(problem, "analytic", "step", samples_per_second=200.0)
    fig = mo.compare([fast, step], signals="gap_error", title="scenarios")
    assert [line.get_label() for line in fig.axes[0].get_lines()] == ["gust", "step"] and fig.get_suptitle() == "scenarios"
    fig = mo.compare([fast, slow])  # the same design name, the same scenario: told apart by their order
    assert [line.get_label() for line in fig.axes[0].get_lines()] == ["analytic #1", "analytic #2"]


@needs_response_axes
def test_compare_uses_the_display_units_of_the_problem(problem):
    metric = problem.with_(display__length="mm", display__ampere_turns="A_turn")
    r = mo.simulate(metric, "analytic", "step", samples_per_second=200.0)
    fig = mo.compare([r])
    gap, coil = fig.axes
    np.testing.assert_allclose(gap.get_lines()[0].get_ydata(), r.gap_error * 1e3, rtol=1e-12)
    np.testing.assert_allclose(coil.get_lines()[0].get_ydata(), r.coil_ampere_turns, rtol=1e-12)
    assert gap.get_ylabel() == "gap error [mm]" and coil.get_ylabel() == "coil [A_turn]"
    # The step's coil comes near the limit: it is drawn, in the same units.
    limits = sorted(line.get_ydata()[0] for line in coil.get_lines()[1:])
    assert limits == pytest.approx([-metric.limits.coil_ampere_turns, metric.limits.coil_ampere_turns])


def test_compare_refuses_nothing_and_non_responses(two):
    with pytest.raises(ValueError, match="no responses to compare"):
        mo.compare([])
    with pytest.raises(TypeError, match="compare takes Responses"):
        mo.compare([two[0], np.zeros(3)])
    assert "compare" in mo.__all__ and mo.compare is mo.api.compare


# --------------------------------------------------------------------------- limits as a DataFrame


@pytest.fixture(scope="module")
def table(problem):
    """Every limit of the problem for its closed form, as the check returns them (a LimitTable)."""
    from maglev_opt.analysis.check import Posing

    return Posing.of(problem).check(mo.closed_form(problem).gains[0])


def test_limits_in_display_units(problem, table):
    frame = limits_dataframe(table, display=problem, models=table.models)
    assert list(frame.columns[:8]) == ["name", *KEY_FIELDS]
    assert {"value", "bound", "margin", "unit", "active", "satisfied"} <= set(frame.columns)
    assert len(frame) == len(table) and frame.attrs["units"] == "display"
    rows = {row.kind + (f", {row.scenario}" if isinstance(row.scenario, str) else ""): row for row in frame.itertuples()}
    pm = table[LimitKey("phase_margin")]
    assert pm.unit == "rad"
    assert rows["phase_margin"].value == pytest.approx(math.degrees(pm.value), rel=1e-12)
    assert rows["phase_margin"].bound == pytest.approx(30.0, rel=1e-12) and rows["phase_margin"].unit == "deg"
    dm = table[LimitKey("delay_margin")]
    assert rows["delay_margin"].value == pytest.approx(1e3 * dm.value) and rows["delay_margin"].unit == "ms"
    gap = table[LimitKey("gap_error", "gust")]
    assert rows["gap_error, gust"].value == pytest.approx(gap.value / INCH, rel=1e-12) and rows["gap_error, gust"].unit == "in"
    coil = table[LimitKey("coil_current", "step")]
    assert rows["coil_current, step"].bound == pytest.approx(15.0) and rows["coil_current, step"].unit == "kA_turn"
    assert rows["coil_current, step"].satisfied == coil.satisfied and rows["coil_current, step"].margin == coil.margin_to_bound
    # The model by name, not by its index into the model set.
    assert rows["phase_margin"].model == model_name(table.models[pm.model])
    assert all(isinstance(m, str) and "mass x" in m for m in frame["model"])


def test_limits_in_si_are_the_limits_themselves(table):
    frame = limits_dataframe(table, units="si", models=table.models)
    assert frame.attrs["units"] == "si"
    assert list(frame["value"]) == [c.value for c in table] and list(frame["bound"]) == [c.bound for c in table]
    assert list(frame["unit"]) == [c.unit for c in table] and list(frame["model"]) == [c.model for c in table]
    assert list(frame["name"]) == [c.name for c in table] and list(frame["kind"]) == [c.key.kind for c in table]


def test_limits_dataframe_needs_pandas_and_a_known_unit_system(table, monkeypatch):
    with pytest.raises(ValueError, match="units must be 'display' or 'si'"):
        limits_dataframe(table, units="imperial")
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(ImportError, match=r"pip install maglev-opt\[notebook\]"):
        limits_dataframe(table)


def test_model_names():
    assert model_name({"mode": "module loop", "mass_factor": 1.1, "stiffness_factor": 0.9, "current_gain_factor": 1.0}) \
        == "mass x1.1, Kz x0.9, KIc x1"
    assert model_name({"mode": "pitch", "mass_factor": 0.5, "stiffness_factor": 1, "current_gain_factor": 1}).startswith("pitch: ")
    assert model_name({"name": "heavy car"}) == "heavy car"


def test_display_scale_is_the_reports_choice(problem):
    assert display_scale("rad", problem) == (pytest.approx(180 / math.pi), "deg")
    assert display_scale("s", problem) == (1e3, "ms")
    assert display_scale("m", problem) == (pytest.approx(1 / INCH), "in")
    assert display_scale("A/s", problem) == (pytest.approx(1e-3), "kA_turn/s")
    assert display_scale("1/s", problem) == (1.0, "1/s")
    assert display_scale("m", None) == (pytest.approx(1e3), "mm")  # the defaults of [display]


def test_the_default_display_units_are_the_problems():
    from maglev_opt.problem import DisplayUnits

    assert vars(DEFAULT_DISPLAY) == dataclasses.asdict(DisplayUnits())


def test_a_limit_list_is_a_list_with_a_dataframe(problem, table):
    limits = LimitList(table.limits, display=problem.display, models=table.models)
    assert limits == list(table.limits) and isinstance(limits, list) and limits[0] is table.limits[0]
    again = pickle.loads(pickle.dumps(limits))  # a checkpoint (run --resume) pickles results
    assert again == limits and again.models == limits.models and again.display == problem.display
    frame = limits.to_dataframe()
    pm = next(c for c in limits if c.key.kind == "phase_margin")
    assert frame.loc[frame["kind"] == "phase_margin", "value"].item() == pytest.approx(math.degrees(pm.value), rel=1e-12)
    assert limits.to_dataframe("si").loc[frame["kind"] == "phase_margin", "value"].item() == pm.value


def test_a_limit_without_models_keeps_its_index():
    limit = Limit.check(LimitKey("phase_margin", channel="heave"), 0.8, 0.6, "lower", "rad", model=3)
    frame = limits_dataframe([limit])
    assert frame["model"].item() == 3 and frame["channel"].item() == "heave"
    assert frame["value"].item() == pytest.approx(math.degrees(0.8))


# The methods on the results people hold: LimitTable (analysis/limits.py) and ControllerTuneResult.constraints
# (jobs/tune.py) delegate to limits_dataframe. Skipped until those files carry them (issue #31 item 6).


def test_a_limit_table_to_dataframe(problem, table):
    if not hasattr(table, "to_dataframe"):
        pytest.skip("LimitTable.to_dataframe is not in maglev_opt/analysis/limits.py yet")
    frame = table.to_dataframe(display=problem)
    pm = table[LimitKey("phase_margin")]
    assert frame.loc[frame["kind"] == "phase_margin", "value"].item() == pytest.approx(math.degrees(pm.value), rel=1e-12)
    assert list(table.to_dataframe(units="si")["value"]) == [c.value for c in table]


def test_tuned_constraints_to_dataframe():
    tuned = mo.tune(mo.load_problem(ROOT / "problems" / "closed_form.toml"))  # the closed form as an NLP: 0.05 s
    if not hasattr(tuned.constraints, "to_dataframe"):
        pytest.skip("ControllerTuneResult.constraints is not a LimitList in maglev_opt/jobs/tune.py yet")
    assert tuned.ok and tuned.constraints == list(tuned.constraints)
    frame = tuned.constraints.to_dataframe()
    assert list(frame["name"]) == [c.name for c in tuned.constraints]
    assert list(tuned.constraints.to_dataframe(units="si")["value"]) == [c.value for c in tuned.constraints]
