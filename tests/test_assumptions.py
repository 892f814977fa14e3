"""Assumed values: a comment that says "assumed" must be listed, each entry's range is a value of its key, and the
sensitivity study's figures against independent ones (the Transrapid's decay rate at its assumed air-spring values)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from maglev_opt.errors import ProblemError
from maglev_opt.jobs.assumptions import figures, moved
from maglev_opt.problem import commented_assumed, load_problem
from problems import ROOT

WORKSHEET = (ROOT / "problems" / "worksheet.toml").read_text()


def _with(tmp_path, text: str):
    path = tmp_path / "p.toml"
    path.write_text(text)
    return path


def test_a_value_whose_comment_says_assumed_must_be_listed(tmp_path):
    text = WORKSHEET.replace('nominal_gap = "2 in"', 'nominal_gap = "2 in"   # assumed: no drawing found')
    with pytest.raises(ProblemError) as err:
        load_problem(_with(tmp_path, text))
    message = str(err.value)
    assert "plant.nominal_gap" in message and "[[problem.assumed]]" in message and "fix:" in message
    listed = text.replace('[[problem.assumed]]\nkey = "vehicle.roll_damping"',
                          '[[problem.assumed]]\nkey = "plant.nominal_gap"\nwhy = "no drawing"\n\n[[problem.assumed]]\nkey = "vehicle.roll_damping"')
    assert load_problem(_with(tmp_path, listed)).info.assumed[1].key == "plant.nominal_gap"


def test_the_cli_says_it_in_one_line_with_exit_2(tmp_path):
    path = _with(tmp_path, WORKSHEET.replace('horizon = "1 s"', 'horizon = "1 s"  # ASSUMED', 1))
    proc = subprocess.run([sys.executable, "-m", "maglev_opt", "analytic", str(path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "scenarios.gust.horizon" in lines[0] and "Traceback" not in proc.stderr


def test_which_comments_count():
    text = "\n".join([
        "[vehicle]",
        'a = "1 m"   # assumed',
        'b = "2 m"   # derived: bounce 1.0 Hz (assumed target, row 39)',  # a value derived from an assumed target
        'c = "# assumed in a string"',  # no comment at all
        "# assumed: a comment line names no key",
        "[[vehicle.frames]]   # frame assumed",  # a table's header comment names no key
        'mass = "3 t"   # Assumed: a quarter of the section',
    ])
    assert commented_assumed(text) == [(2, "vehicle.a"), (7, "vehicle.frames.mass")]


def test_a_range_end_must_be_a_value_of_its_key(tmp_path):
    text = WORKSHEET.replace('key = "vehicle.roll_damping"', 'key = "vehicle.roll_damping"\nlow = "0 m"')
    with pytest.raises(ProblemError, match=r"problem\.assumed\[1\]\.low"):
        load_problem(_with(tmp_path, text))
    fine = WORKSHEET.replace('key = "vehicle.roll_damping"', 'key = "vehicle.roll_damping"\nlow = "0"\nhigh = "0.2"')
    entry = load_problem(_with(tmp_path, fine)).info.assumed[1]
    assert (entry.low, entry.high) == ("0", "0.2")


def test_every_problem_lists_what_its_comments_call_assumed():
    for path in sorted((ROOT / "problems").glob("*.toml")):
        load_problem(path)  # raises on an unlisted one
    keys = {e.key for e in load_problem(ROOT / "problems" / "transrapid.toml").info.assumed}
    assert {"vehicle.frames.spring_half_width", "vehicle.frames.spring_height", "vehicle.lateral_gust_arm",
            "vehicle.magnets.y", "vehicle.magnets.z"} <= keys


def test_moving_a_key_of_every_frame_and_a_default():
    problem = load_problem(ROOT / "problems" / "transrapid.toml")
    half = moved(problem, "vehicle.frames.spring_height", factor=0.5)
    assert [f.spring_height for f in half.section("vehicle").frames] == pytest.approx([0.15] * 4, rel=1e-15)
    ws = load_problem(ROOT / "problems" / "worksheet.toml")  # roll_damping is left to its default there
    assert not ws.gives("vehicle.roll_damping")
    assert moved(ws, "vehicle.roll_damping", factor=2.0).section("vehicle").roll_damping == pytest.approx(
        2 * ws.section("vehicle").roll_damping, rel=1e-15)


@pytest.fixture(scope="module")
def transrapid_design():
    import json

    problem = load_problem(ROOT / "problems" / "transrapid.toml")
    summary = json.loads((ROOT / "results" / "transrapid" / "summary.json").read_text())
    chosen = summary["vehicle_choice"]["design"]
    gains = {ch: [g[k] for k in ("Ka", "Kv", "Ki", "Kf")] for ch, g in summary["vehicle"][chosen]["gains"].items()}
    return problem, gains, summary


@pytest.mark.slow
@pytest.mark.parametrize(("key", "value", "independent"), [
    # The independent rebuild of the frame car (issue #31): the certified decay rate 0.377 1/s becomes these.
    ("vehicle.frames.spring_height", "0 m", 0.311),
    ("vehicle.frames.spring_height", "0.6 m", 0.459),
    ("vehicle.frames.lateral_damping", 0.5, 0.309),
    ("vehicle.frames.lateral_damping", 2.0, 0.505),
    ("vehicle.frames.vertical_damping", 0.5, 0.255),
])
def test_the_transrapid_decay_rate_moves_as_an_independent_rebuild_found(transrapid_design, key, value, independent):
    problem, gains, summary = transrapid_design
    at = moved(problem, key, value=value) if isinstance(value, str) else moved(problem, key, factor=value)
    assert figures(at, gains).decay_rate == pytest.approx(independent, abs=1e-3)


@pytest.mark.slow
def test_the_roll_damping_barely_moves_the_transrapid_decay_rate(transrapid_design):
    """The issue's rebuild: roll damping 0 to 0.1 moves it by 9e-9 (the body carries no magnets)."""
    problem, gains, summary = transrapid_design
    low, high = (figures(moved(problem, "vehicle.roll_damping", value=v), gains).decay_rate for v in (0.0, 0.1))
    assert abs(high - low) < 1e-7
    nominal = figures(problem, gains).decay_rate
    assert nominal == pytest.approx(summary["vehicle"][summary["vehicle_choice"]["design"]]["certificate"]["decay_rate"], abs=1e-5)


@pytest.fixture(scope="module")
def worksheet_study():
    """The sensitivity study of the worksheet's modal closed form (every channel's closed form at its own plant)."""
    from maglev_opt.design.analytic import closed_form_design
    from maglev_opt.jobs.assumptions import sensitivity_study
    from maglev_opt.vehicle import channel_set

    problem = load_problem(ROOT / "problems" / "worksheet.toml")
    controller = channel_set(problem)
    spec = problem.spec
    gains = [closed_form_design(c.plant.mass, c.plant.stiffness, c.plant.current_gain, spec.damping, spec.bandwidth).gains.vector
             for c in controller.channels]
    design = controller.with_gains(gains, "analytic_modal")
    return problem, design, sensitivity_study(problem, design, ())


def test_the_log_derivative_is_the_independent_block_loops(worksheet_study):
    """d(decay rate)/d ln(roll damping) against a central difference of the sway-and-roll block loop (the modal
    decomposition, built apart from the coupled car the study closes) at the same +-1 %."""
    import math

    from maglev_opt.jobs.assumptions import STEP
    from maglev_opt.model.loop_model import loop_model
    from maglev_opt.vehicle import decompose_modes, vehicle_body

    problem, design, study = worksheet_study
    entry = next(e for e in study.entries if e.key == "vehicle.roll_damping")
    model = loop_model(problem)
    sway = design.names.index("sway")
    zeta = problem.section("vehicle").roll_damping

    def block_rate(z):
        body = vehicle_body(problem, model.plant, roll_damping=z)
        dec = decompose_modes(body, model.plant.mass, model.plant.stiffness)
        block = next(b for b in dec.blocks if b.name == "sway and roll")
        return -dec.block_loop(model.structure, [list(design.gains[sway])], list(model.loop_parameters), block).poles.real.max()

    change = block_rate(zeta * (1 + STEP)) - block_rate(zeta * (1 - STEP))
    assert entry.log_derivative["decay_rate"] == pytest.approx(change / (math.log1p(STEP) - math.log1p(-STEP)), rel=1e-7)
    assert entry.derivative["decay_rate"] == pytest.approx(change / (2 * STEP * zeta), rel=1e-7)
    assert not entry.flips and entry.influence == pytest.approx(entry.change) and entry.influence_metric == "decay_rate"


def test_a_flipped_verdict_ranks_first(worksheet_study):
    """Halving the assumed ramp rate breaks the closed form's ramp-rate limits: a verdict flips, so it ranks above the
    roll damping, which only moves the decay rate."""
    problem, design, study = worksheet_study
    keys = [e.key for e in study.entries]
    ramp = study.entries[keys.index("limits.superconductor_ramp_rate")]
    assert any("superconductor ramp rate" in f for f in ramp.flips)
    assert keys.index("limits.superconductor_ramp_rate") < keys.index("vehicle.roll_damping")
    half = next(p for p in ramp.points if p["factor"] == 0.5)["figures"]
    assert half.violated > next(p for p in ramp.points if p["factor"] == 2.0)["figures"].violated


def test_what_cannot_be_moved_is_a_failure_with_its_reason(tmp_path, worksheet_study):
    from maglev_opt.jobs.assumptions import sensitivity_study

    _, design, _ = worksheet_study
    text = WORKSHEET.replace('[[problem.assumed]]\nkey = "vehicle.roll_damping"', "\n".join([
        '[[problem.assumed]]\nkey = "model.mode"\nwhy = "a choice"\n',
        '[[problem.assumed]]\nkey = "loop.pade_order"\nwhy = "a whole number"\n',
        '[[problem.assumed]]\nkey = "constraints.step_gap"\nwhy = "zero by default: no bound"\n',
        '[[problem.assumed]]\nkey = "vehicle.roll_damping"']))
    problem = load_problem(_with(tmp_path, text))
    entries = {e.key: e for e in sensitivity_study(problem, design, ()).entries}
    assert "not a number" in entries["model.mode"].failure
    assert "is 0" in entries["constraints.step_gap"].failure and "low and high" in entries["constraints.step_gap"].failure
    pade = entries["loop.pade_order"]
    assert pade.failure is None and [p["figures"].failure for p in pade.points] == [None, None] and not pade.log_derivative
    assert entries["vehicle.roll_damping"].failure is None


def test_the_cars_limits_are_the_vehicle_stages_on_the_problems_delay_model():
    """car_limits (the sensitivity study's reading of the car's limits at every magnet) against the committed vehicle
    stage: the same values in every scenario the stage does not refine, and the passing step as the stage read it on
    the problem's own delay model before refining it."""
    import json

    from maglev_opt.jobs.vehicle import car_limits
    from maglev_opt.model.loop_model import loop_model
    from maglev_opt.vehicle import channel_set

    problem = load_problem(ROOT / "problems" / "worksheet.toml")
    summary = json.loads((ROOT / "results" / "worksheet" / "summary.json").read_text())
    chosen = summary["vehicle_choice"]["design"]
    v = summary["vehicle"][chosen]
    controller = channel_set(problem)
    design = controller.with_gains([[v["gains"][n][k] for k in ("Ka", "Kv", "Ki", "Kf")] for n in controller.names], chosen)
    found = {c.name: c for c in car_limits(problem, loop_model(problem), design)}
    committed = {row["name"]: row for row in v["limits"] if row["key"].get("scenario") != "step_passing"}
    assert committed and all(found[name].value == pytest.approx(row["value"], rel=1e-9) for name, row in committed.items())
    before = v["motions"]["step_passing"]["on_the_problems_delay_model"]
    for row in before:
        assert found[row["name"]].value == pytest.approx(row["value"], rel=1e-9)


def test_a_check_kept_from_an_earlier_point_is_the_check_made_afresh():
    """The study keeps each channel's check by its posing's bytes: a moved value that leaves a channel's posing as it
    was reuses that check, and one that moves it checks again; every margin is the fresh check's, to the bit."""
    from maglev_opt.design.analytic import closed_form_design
    from maglev_opt.jobs import assumptions
    from maglev_opt.vehicle import channel_set

    problem = load_problem(ROOT / "problems" / "worksheet.toml")
    controller = channel_set(problem)
    spec = problem.spec
    gains = {c.name: list(closed_form_design(c.plant.mass, c.plant.stiffness, c.plant.current_gain, spec.damping,
                                             spec.bandwidth).gains.vector) for c in controller.channels}
    for key, reused in (("vehicle.roll_damping", True), ("scenarios.gust.force", False)):
        assumptions._CHECKS.clear()
        assumptions.figures(problem, gains)  # the nominal point's checks, kept
        kept = len(assumptions._CHECKS)
        at = moved(problem, key, factor=1.5)
        warm = assumptions.figures(at, gains)
        assert (len(assumptions._CHECKS) == kept) == reused, key
        assumptions._CHECKS.clear()
        fresh = assumptions.figures(at, gains)
        assert warm.margins == fresh.margins and warm.violated == fresh.violated, key
