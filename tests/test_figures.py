"""The figures show what an engineer reads (#31 item 4): asserted on the matplotlib objects, cheap inputs, Agg backend."""

from __future__ import annotations

from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.collections import PathCollection  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from maglev_opt.report import figures, sweep_figures, vehicle_figures  # noqa: E402
from problems import INCH, LBF, ROOT, worksheet  # noqa: E402

SWEEP = ROOT / "problems" / "sweep.toml"


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def study():
    from maglev_opt.jobs.analytic import analytic_study

    return analytic_study(worksheet())


def _phase_lines(ax) -> list[Line2D]:
    """The phase curves (not the -180 line, the crossover markers or the phase-margin bars)."""
    return [line for line in ax.get_lines() if len(line.get_xdata()) > 2]


# --- Bode: the phase in a window around the crossover -------------------------------------------------------------


def _delay_loop(T=1e-3, k=100.0, a=300.0):
    """L(s) = k e^{-sT} / (s (1 + s/a)): crossover near k, the delay's phase -wT running to -5700 deg at 1e5 rad/s."""
    w = np.logspace(-1, 5, 700)
    s = 1j * w
    L = k * np.exp(-s * T) / (s * (1 + s / a))
    mag = np.abs(L)
    i = int(np.argmax(mag < 1))
    wc = float(np.exp(np.interp(0.0, [np.log(mag[i]), np.log(mag[i - 1])], [np.log(w[i]), np.log(w[i - 1])])))
    pm = np.pi + np.interp(wc, w, np.unwrap(np.angle(L)))
    r = {"crossover_frequency": wc, "gain_crossovers": [wc], "phase_margin": pm, "Ms": float(np.max(np.abs(1 / (1 + L))))}
    return {"label": "analytic", "omega": w, "L": L, "robustness": r}


def test_bode_phase_window_around_crossover():
    c = _delay_loop()
    wc = c["robustness"]["crossover_frequency"]
    full = np.degrees(np.unwrap(np.angle(c["L"])))
    assert full.min() < -5000  # the loop's phase does run away: the window must come from the crossover
    fig = figures.bode([c], "test")
    phase_ax = fig.axes[1]
    lo, hi = phase_ax.get_ylim()
    assert hi - lo < 720 and lo < -180 < hi
    (line,) = _phase_lines(phase_ax)
    x, y = np.asarray(line.get_xdata()), np.asarray(line.get_ydata())
    drawn = x[np.isfinite(y)]
    assert drawn.min() >= wc / 10 * 0.99 and drawn.max() <= 3 * wc * 1.01
    assert lo <= np.nanmin(y) and np.nanmax(y) <= hi
    # The phase at the crossover reads the phase margin against -180 deg.
    assert np.interp(wc, drawn, y[np.isfinite(y)]) == pytest.approx(-180 + np.degrees(c["robustness"]["phase_margin"]), abs=1.0)


def test_bode_worksheet_loop_is_readable(study):
    from maglev_opt.analysis.robustness import design_margins

    curve = design_margins(study.model, {"analytic": study.design.gains.vector})["analytic"].curve
    fig = figures.bode([curve], "worksheet")
    lo, hi = fig.axes[1].get_ylim()
    assert hi - lo < 720 and lo < -180 < hi  # was -6000 deg to 0
    r = curve["robustness"]
    (line,) = _phase_lines(fig.axes[1])
    x = np.asarray(line.get_xdata())[np.isfinite(line.get_ydata())]
    # Both phase crossovers next to the gain crossover (the lower and the upper gain margin) are in the window.
    below = max(p for p in r["phase_crossovers"] if p < r["crossover_frequency"])
    above = min(p for p in r["phase_crossovers"] if p > r["crossover_frequency"])
    assert x.min() < below and above < x.max()


# --- Fig. 6A: the inputs in display units, the step visible --------------------------------------------------------


def test_gust_input_in_display_units_shows_the_step(study):
    fig = figures.scenario_responses(study.evaluation.responses, "in", "test", force_unit="lbf")
    gust_ax = fig.axes[0]
    assert "[lbf]" in gust_ax.get_ylabel() and "kN" not in gust_ax.get_ylabel()
    (line,) = gust_ax.get_lines()
    y = np.asarray(line.get_ydata())
    force = study.problem.scenarios.gust.force / LBF
    assert y[0] == 0.0 and y.max() == pytest.approx(force, rel=1e-9)  # from rest, then the step
    lo, hi = gust_ax.get_ylim()
    assert lo <= 0.0 and hi >= force and (hi - lo) < 2 * force  # the step spans most of the axis
    descent_ax = fig.axes[1]
    assert "[in]" in descent_ax.get_ylabel()
    assert np.min(descent_ax.get_lines()[0].get_ydata()) == pytest.approx(-study.problem.scenarios.descent.drop / INCH, rel=1e-9)


# --- Pole-zero map: the dominant poles, the far ones listed --------------------------------------------------------

DOMINANT = [-50.5 + 45.7j, -50.5 - 45.7j, -27.2]
FAR = [-315.0 + 1182.5j, -315.0 - 1182.5j, -4441.7 + 3186.3j, -4441.7 - 3186.3j]


def _far_text(fig) -> str:
    return "\n".join(t.get_text() for ax in fig.axes for t in ax.texts)


def test_pole_zero_map_scaled_to_dominant_poles():
    fig = figures.pole_zero_map([28.4, -28.4], DOMINANT + FAR, [-79.4, -79.4, -28.4], "test", scale=62.8, scale_name="bandwidth")
    ax = fig.axes[0]
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    assert x0 > -315 and y1 < 1182  # the far poles are outside the view ...
    assert x0 < -79.4 and x1 > 28.4 and y1 > 45.7  # ... the dominant ones, the zeros and the unstable pole inside
    shown = np.concatenate([c.get_offsets() for c in ax.collections if isinstance(c, PathCollection)])
    assert len(shown) == 2 + 3 + 3 and np.all(np.hypot(shown[:, 0], shown[:, 1]) <= 628)
    text = _far_text(fig)
    assert "closed-loop poles (4)" in text and "-315 ± 1180j" in text and "-4440 ± 3190j" in text and "628" in text


def test_pole_zero_map_default_scale_is_the_slowest_pole():
    fig = figures.pole_zero_map([28.4, -28.4], DOMINANT + FAR, [-79.4], "test")
    assert fig.axes[0].get_xlim()[0] > -315  # 10 x 27.2 rad/s
    assert "closed-loop poles (4)" in _far_text(fig)


def test_pole_zero_map_without_far_poles_has_no_box():
    fig = figures.pole_zero_map([28.4, -28.4], DOMINANT, [-79.4], "test", scale=62.8)
    assert _far_text(fig) == ""


# --- Vehicle: zero to rounding is said, not drawn ------------------------------------------------------------------


class _Response:
    def __init__(self, t, outputs: dict):
        self.t = t
        self._outputs = outputs
        self.system = SimpleNamespace(output_names=tuple(outputs))

    def output(self, name):
        return self._outputs[name]


def _study(responses: dict):
    from maglev_opt.problem import load_problem

    problem = load_problem(ROOT / "problems" / "worksheet.toml")  # the worksheet's car: its 12 modules, lengths in inches
    return SimpleNamespace(problem=problem, form="coupled rigid body", responses=responses)


def _gust_outputs(t, sway=1e-21, gaps=None):
    heave = 5.5e-5 * np.exp(-t / 0.05) * np.sin(t / 0.02)
    out = {"z": heave, "y": sway * np.sin(t), "phi": 4e-21 * np.sin(t), "theta": 6e-22 * np.cos(t), "psi": 8e-23 * t}
    for i in range(12):
        out[f"gap_error_{i + 1}"] = -heave if gaps is None else gaps[i]
    return out


def test_rounding_noise_panel_is_text_not_a_curve():
    t = np.linspace(0, 2, 201)
    fig = vehicle_figures.motions(_study({"gust": _Response(t, _gust_outputs(t))}), "gust", "in")
    heave, sway, pitch, yaw = fig.axes
    assert len(heave.get_lines()) == 1
    for ax, unit in ((sway, "in"), (pitch, "deg"), (yaw, "deg")):
        assert ax.get_lines() == []
        (text,) = [x.get_text() for x in ax.texts]
        assert "zero to rounding" in text and text.endswith(f"{unit})")
    assert "peak 4e-20 in" in sway.texts[0].get_text()  # 1e-21 m in inches
    assert sway.get_xlim()[1] >= 2.0  # the time axis still spans the scenario


def test_small_but_real_motion_is_drawn():
    """1e-6 of the heave is physics (a threshold of 1e-9 of the largest motion): drawn as a curve."""
    t = np.linspace(0, 2, 201)
    fig = vehicle_figures.motions(_study({"gust": _Response(t, _gust_outputs(t, sway=5.5e-11))}), "gust", "in")
    assert len(fig.axes[1].get_lines()) == 1 and len(fig.axes[1].texts) == 0


# --- Vehicle: one line per distinct module curve -------------------------------------------------------------------


def test_module_lines_grouped_with_mirrors():
    t = np.linspace(0, 1, 101)
    a, b, c = np.sin(8 * t) * 1e-4, np.sin(5 * t) * 7e-5, np.exp(-t) * 3e-5
    noise = 1e-16 * np.cos(40 * t)  # rounding: the same curve
    gaps = [a, -a, a + noise, -a, a, -a - noise, b, -b, b, -b, c, 1.01 * c]
    study = _study({"lateral_gust": _Response(t, _gust_outputs(t, gaps=gaps))})
    fig = vehicle_figures.module_gaps(study, "lateral_gust", "in")
    lines = fig.axes[0].get_lines()
    labels = [line.get_label() for line in lines]
    assert len(lines) == 4
    assert labels == ["modules 1, 3, 5 (mirror: 2, 4, 6)", "modules 7, 9 (mirror: 8, 10)", "module 11", "module 12"]
    assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()] == labels


def test_identical_modules_are_one_line():
    t = np.linspace(0, 1, 101)
    study = _study({"gust": _Response(t, _gust_outputs(t))})
    (line,) = vehicle_figures.module_gaps(study, "gust", "in").axes[0].get_lines()
    assert line.get_label() == "modules 1-12"


# --- Heatmaps: display units everywhere, values in the cells -------------------------------------------------------


@pytest.fixture(scope="module")
def sweep_problem():
    from maglev_opt.problem import load_problem
    from maglev_opt.sweep import sweep_grid

    problem = load_problem(SWEEP, ['display.length="mm"', 'display.mass="t"'])  # the Transrapid's units
    return problem, sweep_grid(problem)


def test_heatmap_in_display_units_with_cell_values(sweep_problem):
    problem, grid = sweep_problem
    n0, n1 = grid.axes[0].points, grid.axes[1].points
    Z = np.linspace(2.9e-5, 6.9e-5, n0 * n1).reshape(n1, n0)  # peak gap errors [m]
    fig = sweep_figures.value_map(problem, grid, Z, "cf_gust_peak_gap_error", "peak gap error", "m")
    ax, bar = fig.axes
    assert "[t]" in ax.get_xlabel() and "[mm]" in ax.get_ylabel()
    assert bar.get_ylabel().endswith("[mm]")
    texts = [t.get_text() for t in ax.texts]
    assert len(texts) == n0 * n1
    assert sorted(float(x) for x in texts) == pytest.approx(sorted(float(f"{v:.3g}") for v in (Z * 1e3).ravel()))
    masses = [float(x.get_text()) for x in ax.get_xticklabels()]
    assert masses == pytest.approx([v / 1000 for v in grid.axes[0].values], rel=1e-3)


def test_heatmap_compound_unit_and_missing_cells(sweep_problem):
    problem, grid = sweep_problem
    n0, n1 = grid.axes[0].points, grid.axes[1].points
    Z = np.full((n1, n0), 2.6e7)  # Kf [A/m]
    Z[0, 0] = np.nan  # a failed point: blank, no value
    fig = sweep_figures.value_map(problem, grid, Z, "cf_Kf", "Kf", "A/m")
    ax, bar = fig.axes
    assert bar.get_ylabel() == "cf_Kf [kA_turn/ft]"  # the problem's gain_length
    assert len(ax.texts) == n0 * n1 - 1
    assert {t.get_text() for t in ax.texts} == {"7920"}  # 2.6e7 A/m = 7924.8 kA_turn/ft


def test_heatmap_display_unit_conversions():
    d = SimpleNamespace(length="in", force="lbf", ampere_turns="kA_turn", mass="slug", gain_length="ft")
    assert figures.display_unit("m", d) == ("in", pytest.approx(1 / INCH))
    assert figures.display_unit("A/m", d) == ("kA_turn/ft", pytest.approx(0.3048e-3))
    assert figures.display_unit("N", d) == ("lbf", pytest.approx(1 / LBF))
    assert figures.display_unit("1/s", d) == ("1/s", 1.0)
