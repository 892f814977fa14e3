"""`maglev-opt run` end to end: report structure, its numbers against summary.json, the reference results, rendering.

The structure tests share one fast run (module fixture): problems/sweep.toml (ideal loop) on a 2 x 2
grid with the closed form imposed at the sweep points, two limits for the tuner (the descent gap and
Ms; it converges in seconds with limits active), and the vehicle study with one nonlinear scenario
and no Monte Carlo. Every stage runs and every kind of figure is drawn.
"""

from __future__ import annotations

import functools
import json
import math
import os
import re
import shutil
import subprocess
from fnmatch import fnmatchcase
from html.parser import HTMLParser
from types import SimpleNamespace

import numpy as np
import pytest

from maglev_opt.cli.main import main
from maglev_opt.report.html import SECTIONS
from maglev_opt.units import Q_
from problems import ROOT

SWEEP = ROOT / "problems" / "sweep.toml"
CLOSED_FORM = ROOT / "problems" / "closed_form.toml"
# problems/sweep.toml carries the worksheet's loop, limits and model set (issue #13); this run keeps
# the small ideal-loop problem it was written for: two limits, the nominal model.
_SMALL = ['loop.coil_time_constant="0 s"', 'loop.delay="0 s"', 'loop.sensor_bandwidth="0 Hz"', 'constraints.gust_gap="0 in"',
          'constraints.coil_limit_scenarios="none"', 'constraints.phase_margin="0 deg"', 'constraints.delay_margin="0 s"',
          'limits.superconductor_ramp_rate="0 A/s"', "uncertainty.mass_min=1.0", "uncertainty.mass_max=1.0",
          "uncertainty.stiffness=0.0", "uncertainty.current_gain=0.0"]
FAST = ["--set", "sweep.mass_points=2", "--set", "sweep.nominal_gap_points=2", "--set", 'sweep.tuning="closed_form"',
        "--set", 'constraints.descent_gap="0.05 in"', "--set", "constraints.max_sensitivity=2.5",
        *sum((["--set", item] for item in _SMALL), [])]


def _fast_vehicle(monkeypatch):
    import maglev_opt.jobs.run as job

    # The nonlinear module check costs ~13 s per design and scenario set; one scenario shows the table. The CLI's run
    # takes the default RunSettings: these tests give it theirs (the library passes settings=... instead).
    monkeypatch.setattr(job, "RunSettings", functools.partial(job.RunSettings, monte_carlo=False, nonlinear_scenarios=("gust",)))


class ReportParser(HTMLParser):
    """Sections, inlined figures, tagged numbers and the balance of the structural tags."""

    STRUCTURAL = ("html", "body", "section", "figure", "table", "svg")

    def __init__(self):
        super().__init__()
        self.sections, self.figures, self.tagged, self.external = [], {}, [], []
        self.stack: list[str] = []
        self._figure = None
        self._tag = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag in self.STRUCTURAL:
            self.stack.append(tag)
        if tag == "section":
            self.sections.append(a.get("id"))
        if tag == "figure":
            self._figure = a.get("data-figure")
            self.figures[self._figure] = False
        if tag == "svg" and self._figure is not None:
            self.figures[self._figure] = True
        if tag in ("img", "script", "link", "iframe") and (a.get("src") or a.get("href")):
            self.external.append((tag, a))
        if "data-path" in a:
            self._tag = dict(a, text="")

    def handle_endtag(self, tag):
        if tag in self.STRUCTURAL:
            assert self.stack and self.stack[-1] == tag, f"unbalanced </{tag}> (open: {self.stack[-3:]})"
            self.stack.pop()
        if tag == "figure":
            self._figure = None
        if tag == "span" and self._tag is not None:
            self.tagged.append(self._tag)
            self._tag = None

    def handle_data(self, data):
        if self._tag is not None:
            self._tag["text"] += data


def lookup(summary: dict, path: str):
    node = summary
    for part in path.split("/"):
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "sweep_small"
    with pytest.MonkeyPatch.context() as mp:
        _fast_vehicle(mp)
        code = main(["run", str(SWEEP), "--out", str(out), *FAST])
    summary = json.loads((out / "summary.json").read_text())
    html = (out / "report.html").read_text(encoding="utf-8")
    parser = ReportParser()
    parser.feed(html)
    parser.close()
    return SimpleNamespace(code=code, out=out, summary=summary, html=html, parsed=parser)


def test_every_stage_ran_and_passed_so_the_run_exits_0(fast_run):
    """The fast run's known outcome, stage by stage (problems/sweep.toml: the worksheet's loop, limits and model set,
    the vehicle's modes in the tuner): every stage ok, export skipped; a failing stage's exit 1 is tested on its own below."""
    s = fast_run.summary
    statuses = {name: st["status"] for name, st in s["stages"].items()}
    expected = dict.fromkeys(("analytic", "tune", "robustness", "certificate", "vehicle", "sweep"), "ok")
    expected["export"] = "skipped"  # no [controller] table: no digital controller
    assert statuses == expected, s["stages"]
    assert s["tune"]["status"] == "optimal"
    assert any(c["active"] for c in s["tune"]["constraints"])
    assert s["sweep"]["points"] == 4
    assert s["vehicle_choice"]["design"] == "tuned"
    assert fast_run.code == 0 and s["exit_code"] == 0 and s["status"] == "verified"


def test_outputs_and_problem_file(fast_run):
    from maglev_opt.problem import load_problem

    out = fast_run.out
    for name in ("report.html", "summary.json", "problem.toml", "sweep.sqlite", "sweep.csv"):
        assert (out / name).is_file(), name
    # problem.toml is the problem with the overrides applied: loading it gives the same problem.
    again = load_problem(out / "problem.toml")
    assert again.digest() == fast_run.summary["problem"]["digest"]
    assert again.section("sweep").mass_points == 2 and again.section("constraints").max_sensitivity == 2.5
    for f in fast_run.summary["figures"]:
        assert (out / f["png"]).stat().st_size > 2000 and (out / f["svg"]).is_file(), f


def test_html_has_every_section_and_figure_inline(fast_run):
    p = fast_run.parsed
    assert p.stack == [], f"unclosed tags {p.stack}"
    assert p.sections == [sid for sid, _ in SECTIONS]
    names = {f["name"] for f in fast_run.summary["figures"]}
    required = {"pole_zero_map", "responses", "bode", "nyquist", "design_comparison", "vehicle_gust", "heatmap_cf_Kf", "heatmap_tuning_gain"}
    assert required <= names, required - names
    assert set(p.figures) == names and all(p.figures.values()), "every figure of summary.json inlined as SVG"
    assert not p.external, f"report.html must be self-contained, found {p.external}"
    assert '<tr class="active">' in fast_run.html, "the constraints table marks the active limits"
    for heading in ("Worksheet slips and corrections", "Gains: closed form against tuned", "Constraints", "Certificates"):
        assert heading in fast_run.html


def _si_of_text(tag: dict) -> float:
    number = float(tag["text"].split()[0])
    unit, si = tag["data-unit"], tag["data-si"]
    if unit == "Hz" and si == "rad/s":  # cycles per second, stored in rad/s (a field stored in Hz is shown as it is)
        return number * 2 * math.pi
    if unit == si == "ULP":  # a count of float32 steps: not a pint unit, shown as stored
        return number
    return number if not unit else Q_(number, unit).to(si or "dimensionless").magnitude


def test_report_numbers_match_summary_json(fast_run):
    numbers = [t for t in fast_run.parsed.tagged if "data-unit" in t]
    texts = [t for t in fast_run.parsed.tagged if "data-text" in t]
    assert len(numbers) > 150 and len(texts) > 30
    wrong = []
    for t in numbers:
        stored = lookup(fast_run.summary, t["data-path"])
        shown = _si_of_text(t)
        # The page prints data-digits significant digits: the rounding is at most half a unit in the last one.
        if not math.isclose(shown, stored, rel_tol=10 ** (1 - int(t["data-digits"])), abs_tol=1e-300):
            wrong.append((t["data-path"], t["text"], stored))
    for t in texts:
        stored = lookup(fast_run.summary, t["data-path"])
        expected = ("yes" if stored else "no") if isinstance(stored, bool) else str(stored)
        if t["text"] != expected:
            wrong.append((t["data-path"], t["text"], stored))
    assert not wrong, wrong[:20]
    paths = {t["data-path"] for t in numbers}
    for key in ("analytic/gains/Kf", "tune/gains/Kf", "robustness/analytic/Ms", "certificate/analytic/decay_rate",
                "tune/constraints/0/value", "sweep/points"):
        assert key in paths, key


def test_printed_units_agree_with_the_units_maps(fast_run):
    """The SI unit a number is converted from is the one summary.json's units maps give for that field."""
    s = fast_run.summary
    checked = 0
    for t in (t for t in fast_run.parsed.tagged if "data-unit" in t):
        parts = t["data-path"].split("/")
        expected = None
        if parts[0] in ("analytic", "tune") and "scenarios" in parts:
            expected = s["units"]["analytic"]["scenarios"][parts[-1]]
        elif parts[0] == "vehicle" and parts[2] == "motions":
            units = s["vehicle"][parts[1]]["units"]["motions"]
            expected = units["time"] if parts[5] == "time" else units.get(parts[4])
        elif parts[0] == "robustness":
            expected = s["units"]["robustness"][parts[2]]
        elif parts[0] in ("analytic", "tune") and parts[1] == "gains":
            expected = s["units"]["analytic"]["gains"][parts[2]]
        if expected is None:
            continue
        assert t["data-si"] == ("" if expected == "1" else expected), (t, expected)
        checked += 1
    assert checked > 40


def test_display_units_in_the_report(fast_run):
    # The worksheet's units: Kf in kA-turn per foot, gaps in inches, mass in slug.
    assert re.search(r'data-path="analytic/gains/Kf"[^>]*>[0-9.]+ kA_turn/ft<', fast_run.html)
    assert re.search(r'data-path="analytic/scenarios/gust/peak_gap_error"[^>]*>[0-9.e-]+ in<', fast_run.html)


def test_a_failing_stage_is_data_and_the_run_goes_on(tmp_path, monkeypatch):
    from maglev_opt.design import tuning

    def broken(self, *args, **kwargs):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(tuning.Tuner, "solve", broken)
    _fast_vehicle(monkeypatch)
    code = main(["run", str(CLOSED_FORM), "--out", str(tmp_path)])
    s = json.loads((tmp_path / "summary.json").read_text())
    # A crash is a bug, never a design failure: exit 4, recorded as error, with its whole traceback beside the summary.
    assert code == 4 and s["exit_code"] == 4 and s["status"] == "error"
    assert s["stages"]["tune"]["status"] == "error" and "solver exploded" in s["stages"]["tune"]["message"]
    assert s["stages"]["tune"]["exit_code"] == 4
    saved = (tmp_path / "traceback-tune.txt").read_text()
    assert "RuntimeError: solver exploded" in saved and "def broken" not in saved and "in broken" in saved
    # Later stages go on with the design that exists.
    assert s["stages"]["certificate"]["status"] == "ok" and list(s["certificate"]) == ["analytic"]
    assert list(s["vehicle"]) == ["analytic"]
    assert "solver exploded" in (tmp_path / "report.html").read_text()


def test_bad_input_exits_2(tmp_path, capsys):
    assert main(["run", str(tmp_path / "missing.toml")]) == 2
    assert "no such problem file" in capsys.readouterr().err


# ---------------------------------------------------------------------- reference results
#: (pattern, rtol, atol) per field of summary.json, first matching pattern wins (paths joined by "/").
#: rtol None: not compared (wall-clock times, solver internals that differ between BLAS builds, file paths,
#: and where on a plateau a peak or a worst case sits: the peak's value is compared, its location is not).
TOLERANCES = (
    ("seconds", None, 0), ("*/seconds", None, 0), ("*time_s", None, 0), ("*/traceback", None, 0), ("*/P", None, 0), ("*/P/*", None, 0),
    ("*/source", None, 0), ("sweep/database", None, 0), ("figures*", None, 0), ("tune/solver/*", None, 0),
    ("tune/channels/*/solver/*", None, 0), ("*time_s/*", None, 0),
    ("*_time", None, 0), ("tune/constraints/*/time", None, 0), ("tune/constraints/*/model", None, 0),
    # The LMI solver's internals (pivots, residual margins, rounding radii) move with the Clarabel build; the verdicts do not.
    ("*/verification/*", None, 0), ("*/p_min_pivot", None, 0), ("*/gamma_lmi", None, 0), ("*/lmi_decay_rate", None, 0),
    ("*/n_solves", None, 0), ("*/rounding/*", None, 0), ("*/relative_gap", None, 0), ("*/affinity_residual", None, 0),
    ("*/history/*", None, 0),
    # An LMI solved at the edge of its feasibility ends 'optimal' on one BLAS build and 'optimal_inaccurate' on another
    # (and the certificate falls back from the LMI's P to the Lyapunov one): the certificate's verdict and rate are compared.
    ("certificate/*/solver/*", None, 0), ("certificate/*/p_source", None, 0),
    # The block certificate's slack is the LMI solution's (mu / trace P) and moves with it; its verdict is compared.
    ("*/margin_per_trace", None, 0), ("*/tolerated_coupling", None, 0),
    # A residual of A N = 0 measures rounding, nothing else.
    ("*/marginal_modes/residual", None, 0),
    # Which of two mirror-image modules is the worst is a tie broken by rounding; the worst value is compared.
    ("*/worst_module", None, 0),
    # Integral action drives final gap errors to zero: what is left is rounding (1e-17 m and below).
    ("*/final_gap_error", 1e-6, 1e-12),
    # Shares of a mode's energy are in [0, 1]; the tiny ones are rounding.
    ("*/mode_energy_shares/*", 1e-6, 1e-9), ("*/motion_energy_shares/*", 1e-6, 1e-9),
    # Monte Carlo ride figures are seeded estimates whose sampling error is ~0.5% of the exact RMS (which is compared at
    # the design's tolerance): 1e-3, and their difference to the exact RMS (a difference of near-equal numbers) absolutely.
    ("*/monte_carlo_worst_relative_difference", 1e-6, 2e-3), ("*/monte_carlo/*", 1e-3, 0),
    # The nonlinear module check is an adaptive integration whose step sequence moves with the last bits of its inputs
    # (its budget is a count of evaluations, vehicle/_nonlinear.py): its figures are compared at 1e-3.
    ("vehicle/*/nonlinear/*", 1e-3, 1e-9),
    # SLSQP stops at its tolerance (and the KKT check at its own): the tuned gains and everything evaluated on them agree to about 1e-6; 1e-4 leaves room.
    ("tune/*", 1e-4, 0), ("robustness/tuned/*", 1e-4, 0), ("certificate/tuned/*", 1e-4, 0), ("vehicle/tuned/*", 1e-4, 0),
    # Certified decay rates come from a bisection with rtol 1e-8 and a back-off of up to 2e-5.
    ("certificate/*", 1e-4, 0),
    # Everything else is closed form, exact matrix exponentials or Hamiltonian H-inf: 1e-6.
    ("*", 1e-6, 0),
)
#: Eigenvalues that are zero in exact arithmetic come out at 1e-13 of the largest: poles get an absolute floor of 1e-9 of it.
POLE = re.compile(r"^(.*poles)/\d+/(re|im)$")
#: Figures that are zero in exact arithmetic (a symmetric car's pitch under a heave input, its sway per gap) come out
#: as rounding, 1e-16 of their neighbours, and differ between BLAS builds: each gets an absolute floor of 1e-9 of the
#: largest figure it sits among in the reference, and the time of a peak below that floor is not compared.
ROUNDING_FLOOR = 1e-9
MOTION = re.compile(r"^(.*/motions/[^/]+)/([^/]+)/(peak|peak_signed|final|time)$")
SIBLINGS = re.compile(r"^(.*/(?:lift|sc_ampere_turn_rate_per_offset))/[^/]+$")
#: The module a limit names, where mirror-image modules tie (their value is compared at the limit's own path).
MODULE = re.compile(r"module \d+")


def _rounding_floor(path: str, ref: dict, pole_scale: dict) -> float | None:
    """The absolute floor of a figure that may be zero in exact arithmetic; None: not compared (a peak's time in rounding)."""
    if m := POLE.match(path):
        return ROUNDING_FLOOR * pole_scale.get(m.group(1), 0.0)
    if path.endswith("/full_loop_spectral_abscissa"):  # the force-free integrators' eigenvalue 0
        return ROUNDING_FLOOR * pole_scale.get(path.removesuffix("/stability/full_loop_spectral_abscissa") + "/poles", 0.0)
    if path.endswith("/force_free_rate_at_zero_frequency"):  # zero when bounded: 1e-9 of the rate is the test itself
        return ROUNDING_FLOOR * abs(ref.get(path.removesuffix("at_zero_frequency") + "single_module_offset", 0.0))
    if m := MOTION.match(path):
        scenario = m.group(1) + "/"
        floor = ROUNDING_FLOOR * max((abs(v) for k, v in ref.items() if k.startswith(scenario) and k.endswith("/peak")
                                      and isinstance(v, (int, float))), default=0.0)
        if m.group(3) == "time":
            return 0.0 if abs(ref.get(f"{m.group(1)}/{m.group(2)}/peak", 0.0)) > floor else None
        return floor
    if m := SIBLINGS.match(path):
        prefix = m.group(1) + "/"
        return ROUNDING_FLOOR * max((abs(v) for k, v in ref.items() if k.startswith(prefix) and isinstance(v, (int, float))
                                     and not isinstance(v, bool)), default=0.0)
    return 0.0


def _tolerance(path: str) -> tuple[float | None, float]:
    for pattern, rtol, atol in TOLERANCES:
        if fnmatchcase(path, pattern):
            return rtol, atol
    raise AssertionError(path)


def _flatten(obj, prefix=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _flatten(v, f"{prefix}/{k}" if prefix else str(k))
    elif isinstance(obj, list):
        yield f"{prefix}#len", len(obj)
        for i, v in enumerate(obj):
            yield from _flatten(v, f"{prefix}/{i}")
    else:
        yield prefix, obj


def summary_differences(fresh: dict, reference: dict) -> list[str]:
    """Every field that differs beyond its tolerance, as 'path: fresh != reference (rtol)' lines."""
    a, b = dict(_flatten(fresh)), dict(_flatten(reference))
    pole_scale: dict[str, float] = {}
    for path, v in b.items():
        m = POLE.match(path)
        if m and isinstance(v, (int, float)):
            pole_scale[m.group(1)] = max(pole_scale.get(m.group(1), 0.0), abs(v))
    out = []
    for path in sorted(set(a) | set(b)):
        rtol, atol = _tolerance(path.removesuffix("#len"))
        if rtol is None:
            continue
        if path not in a or path not in b:
            out.append(f"{path}: {'missing in the fresh run' if path not in a else 'new (not in the reference)'}")
            continue
        x, y = a[path], b[path]
        if isinstance(x, (int, float)) and isinstance(y, (int, float)) and not isinstance(x, bool) and not isinstance(y, bool):
            floor = _rounding_floor(path, b, pole_scale)
            if floor is not None and not math.isclose(x, y, rel_tol=rtol, abs_tol=max(atol, floor, 1e-300)):
                out.append(f"{path}: {x!r} != {y!r} (rtol {rtol:g})")
        elif path.endswith("/name") and isinstance(x, str) and isinstance(y, str) and "/limits/" in path:
            if MODULE.sub("module #", x) != MODULE.sub("module #", y):
                out.append(f"{path}: {x!r} != {y!r}")
        elif x != y:
            out.append(f"{path}: {x!r} != {y!r}")
    return out


#: Reference problems whose whole run is too long for the suite, and what checks their committed results instead.
LONG_RUNS = {"transrapid": "its run takes 4 min (232 s on 2 cores, 119 s of it the export of 20 channels: their sampled "
                           "tuning, the sampled car and the C's proofs); tests/reference/test_committed_transrapid.py checks the "
                           "committed results",
             "urban": "its run takes 6 min (339 s on 2 cores: 15 modal channels tuned, the 140-state car and its 34 assumed "
                      "values' sensitivities, 162 s of it the export at 4 kHz with its tuning for sampling); "
                      "tests/reference/test_committed_urban.py checks the committed results"}


def _reference_problems():
    # A full sweep (2500 points for sweep.toml) does not belong in a test run; its points are tested in tests/sweep.
    return [p for p in sorted((ROOT / "problems").glob("*.toml")) if "[sweep]" not in p.read_text() and p.stem not in LONG_RUNS]


def _committed(path) -> str | None:
    """The committed text of ``path`` (git's HEAD), else the file's; None when neither exists.

    `make results` rewrites results/ before a commit: the file on disk would then be the fresh run's own output, and
    the comparison of a fresh run with it would prove nothing (`make run` writes into runs/, not results/).
    """
    rel = path.relative_to(ROOT).as_posix()
    try:
        shown = subprocess.run(["git", "-C", str(ROOT), "show", f"HEAD:{rel}"], capture_output=True, text=True, timeout=60)
        if shown.returncode == 0:
            return shown.stdout
    except (OSError, subprocess.TimeoutExpired):
        pass
    return path.read_text() if path.exists() else None


@pytest.mark.slow
@pytest.mark.parametrize("problem", _reference_problems(), ids=lambda p: p.stem)
def test_fresh_run_equals_committed_reference(problem, tmp_path):
    reference_path = ROOT / "results" / problem.stem / "summary.json"
    text = _committed(reference_path)
    if text is None:
        pytest.skip(f"no reference {reference_path.relative_to(ROOT)} yet: run `make results` and commit results/")
    reference = json.loads(text)
    if "stages" not in reference:
        pytest.skip(f"{reference_path.relative_to(ROOT)} was written by an older job (not `maglev-opt run`): run `make results`")
    cwd = os.getcwd()
    os.chdir(ROOT)  # the same relative problem path as `make results`
    try:
        main(["run", str(problem.relative_to(ROOT)), "--out", str(tmp_path)])
    finally:
        os.chdir(cwd)
    fresh = json.loads((tmp_path / "summary.json").read_text())
    diffs = summary_differences(fresh, reference)
    assert not diffs, f"{len(diffs)} fields of {reference_path.relative_to(ROOT)} moved from the committed file (if intended, regenerate with `make results` and commit):\n" + "\n".join(diffs[:40])


def test_reference_comparison_reports_a_moved_number():
    ref = {"analytic": {"gains": {"Kf": 1.0}}, "tune": {"gains": {"Kf": 2.0}}, "seconds": 3.0}
    moved = json.loads(json.dumps(ref))
    moved["analytic"]["gains"]["Kf"] = 1.0 + 1e-5
    moved["tune"]["gains"]["Kf"] = 2.0 * (1 + 1e-5)
    moved["seconds"] = 99.0
    assert summary_differences(moved, ref) == ["analytic/gains/Kf: 1.00001 != 1.0 (rtol 1e-06)"]


def test_reference_comparison_floors_rounding_but_not_a_real_motion():
    """A pitch that is zero by symmetry (1e-17 beside a 0.3 m heave) may move, and its peak's time with it; a real
    pitch, a moved limit or a limit of another scenario may not; mirror-image modules tie."""
    def car(pitch, pitch_time, heave=0.3, limit="vehicle peak coil current, descent, module 2", value=724.3):
        return {"vehicle": {"analytic": {
            "motions": {"descent": {"z": {"peak": heave, "time": 10.0}, "theta": {"peak": pitch, "time": pitch_time}}},
            "lift": {"heave_per_gap": 1.22, "sway_per_gap": pitch},
            "limits": [{"name": limit, "value": value}]}}}

    ref = car(2.6e-18, 9.85)
    assert summary_differences(car(1.8e-18, 9.79, limit="vehicle peak coil current, descent, module 8"), ref) == []
    real = car(2.0e-4, 1.5)
    moved_pitch = 2.0e-4 * (1 + 1e-5)
    assert summary_differences(car(moved_pitch, 1.5), real) == [
        f"vehicle/analytic/lift/sway_per_gap: {moved_pitch!r} != 0.0002 (rtol 1e-06)",
        f"vehicle/analytic/motions/descent/theta/peak: {moved_pitch!r} != 0.0002 (rtol 1e-06)"]
    assert summary_differences(car(2.0e-4, 1.6), real) == ["vehicle/analytic/motions/descent/theta/time: 1.6 != 1.5 (rtol 1e-06)"]
    moved = summary_differences(car(2.6e-18, 9.85, limit="vehicle peak coil current, gust, module 2", value=725.0), ref)
    assert moved == ["vehicle/analytic/limits/0/name: 'vehicle peak coil current, gust, module 2' != 'vehicle peak coil current, descent, module 2'",
                     "vehicle/analytic/limits/0/value: 725.0 != 724.3 (rtol 1e-06)"]


# ---------------------------------------------------------------------- rendering
@pytest.mark.slow
def test_report_renders_in_headless_chromium(fast_run, tmp_path):
    # Installing the browser is the CI script's job (.ci/run), never a test's.
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("no chromium or chromium-browser on PATH (.ci/run installs Debian's chromium package)")
    shot = tmp_path / "report.png"
    cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1280,4000",
           f"--screenshot={shot}", (fast_run.out / "report.html").as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert shot.exists(), f"no screenshot: {proc.stderr[-2000:]}"
    import matplotlib.pyplot as plt

    image = plt.imread(shot)
    assert image.shape[0] >= 1000 and image.shape[1] >= 1000
    gray = image[..., :3].mean(axis=2)
    # A blank page is one colour; text, tables and figures give a spread of grey levels over many rows.
    assert gray.std() > 0.05, f"screenshot looks blank (std {gray.std():.4f})"
    assert np.mean(gray < 0.5) > 0.005, "almost no dark pixels: no text rendered"


# ---------------------------------------------------------------------- README
def test_the_run_verdict_follows_its_worst_stage():
    """The exit-code rule, decided once (RunVerdict), on hand-made records: each outcome its own expected code."""
    from maglev_opt.jobs.run import STAGES, RunVerdict, StageRecord

    ok = {name: StageRecord("ok", "", 0) for name in STAGES}
    assert RunVerdict.of(ok) == RunVerdict("verified", 0, True)
    skipped = dict(ok, sweep=StageRecord("skipped", "no [sweep]", 0))
    assert RunVerdict.of(skipped).exit_code == 0
    failed = dict(ok, certificate=StageRecord("failed", "not certified", 1))
    assert RunVerdict.of(failed) == RunVerdict("design_failure", 1, True)
    crashed = dict(failed, vehicle=StageRecord("error", "ValueError: x", 4, traceback=("...",)))
    assert RunVerdict.of(crashed) == RunVerdict("error", 4, True) and "traceback" in crashed["vehicle"].to_dict()
    bad_input = dict(failed, tune=StageRecord("failed", "bad key", 2))
    assert RunVerdict.of(bad_input) == RunVerdict("design_failure", 2, True)
    partial = {name: ok[name] for name in STAGES[:3]}
    assert RunVerdict.of(partial) == RunVerdict("interrupted", 1, False)
