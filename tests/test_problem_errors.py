"""Malformed problem files: each gives exit 2 and one line naming the file and the key, never a traceback."""

import math

import pytest

from maglev_opt.cli.main import main

BASE = """
[plant]
mass = "4192.5 slug"
stiffness = "3372000 lbf/ft"
current_gain = "17984 lbf/kA_turn"
nominal_gap = "2 in"

[spec]
damping = 0.7071
bandwidth = "10 Hz"
"""

# (id, TOML text, the key the message must name)
CASES = [
    ("unknown-key", BASE.replace('nominal_gap = "2 in"', 'nominal_gap = "2 in"\nmas = "1 kg"'), "plant.mas"),
    ("unknown-section", BASE + "\n[plnt]\nmass = 1\n", "plnt"),
    ("unknown-subsection", BASE + '\n[scenarios.gusty]\nforce = "1 N"\n', "scenarios.gusty"),
    ("missing-mass", BASE.replace('mass = "4192.5 slug"\n', ""), "plant.mass"),
    ("missing-damping", BASE.replace("damping = 0.7071\n", ""), "spec.damping"),
    ("missing-spec-table", BASE.split("[spec]")[0], "spec.damping"),
    ("missing-plant-table", "[spec]\ndamping = 0.7\nbandwidth = \"10 Hz\"\n", "plant.mass"),
    ("mass-wrong-dimension", BASE.replace('"4192.5 slug"', '"4192.5 m"'), "plant.mass"),
    ("stiffness-wrong-dimension", BASE.replace('"3372000 lbf/ft"', '"3372000 lbf"'), "plant.stiffness"),
    ("bandwidth-wrong-dimension", BASE.replace('"10 Hz"', '"10 m"'), "spec.bandwidth"),
    ("bandwidth-ambiguous", BASE.replace('"10 Hz"', '"10 1/s"'), "spec.bandwidth"),
    ("gap-wrong-dimension", BASE.replace('"2 in"', '"2 s"'), "plant.nominal_gap"),
    ("mass-negative", BASE.replace('"4192.5 slug"', '"-4192.5 slug"'), "plant.mass"),
    ("mass-zero", BASE.replace('"4192.5 slug"', '"0 slug"'), "plant.mass"),
    ("gap-zero", BASE.replace('"2 in"', '"0 in"'), "plant.nominal_gap"),
    ("stiffness-negative", BASE.replace('"3372000 lbf/ft"', '"-3372000 lbf/ft"'), "plant.stiffness"),
    ("mass-no-unit", BASE.replace('"4192.5 slug"', "4192.5"), "plant.mass"),
    ("mass-unparsable", BASE.replace('"4192.5 slug"', '"lots of slug"'), "plant.mass"),
    ("mass-not-a-number", BASE.replace('"4192.5 slug"', "true"), "plant.mass"),
    ("mode-bad-choice", BASE + '\n[model]\nmode = "fantasy"\n', "model.mode"),
    ("damping-string", BASE.replace("damping = 0.7071", 'damping = "high"'), "spec.damping"),
    ("current-gain-without-stiffness", BASE.replace('stiffness = "3372000 lbf/ft"\n', ""), "plant.stiffness"),
    ("overdetermined-plant", BASE.replace('nominal_gap = "2 in"', 'nominal_gap = "2 in"\nnominal_ampere_turns = "50 kA_turn"'), "plant.nominal_ampere_turns"),
    ("first-principles-no-gap", BASE.replace('stiffness = "3372000 lbf/ft"\ncurrent_gain = "17984 lbf/kA_turn"\nnominal_gap = "2 in"\n', 'nominal_ampere_turns = "50 kA_turn"\n'), "plant.nominal_gap"),
    ("delay-negative", BASE + '\n[loop]\ndelay = "-1 ms"\n', "loop.delay"),
    ("pade-order-float", BASE + '\n[loop]\npade_order = 2.5\n', "loop.pade_order"),
    ("pade-order-too-high", BASE + '\n[loop]\npade_order = 40\n', "loop.pade_order"),
    ("display-unit-wrong", BASE + '\n[display]\nlength = "lbf"\n', "display.length"),
    ("section-is-value", BASE + '\nlimits = 3\n', "limits"),
    ("coil-limit-wrong-dimension", BASE + '\n[limits]\ncoil_ampere_turns = "15 kN"\n', "limits.coil_ampere_turns"),
    ("infinite-mass", BASE.replace('"4192.5 slug"', '"inf slug"'), "plant.mass"),
]


@pytest.mark.parametrize("case, text, key", CASES, ids=[c[0] for c in CASES])
def test_malformed_problem(tmp_path, capsys, case, text, key):
    path = tmp_path / f"{case}.toml"
    path.write_text(text)
    code = main(["analytic", str(path)])
    captured = capsys.readouterr()
    assert code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert str(path) in lines[0] and key in lines[0] and "fix:" in lines[0]
    assert "Traceback" not in captured.err and captured.out == ""


def test_unparsable_toml(tmp_path, capsys):
    path = tmp_path / "broken.toml"
    path.write_text('[plant\nmass = "1 kg"\n')
    assert main(["analytic", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and "line" in err and "fix:" in err


def test_missing_file(tmp_path, capsys):
    assert main(["analytic", str(tmp_path / "nope.toml")]) == 2
    assert "no such problem file" in capsys.readouterr().err


@pytest.mark.parametrize("override, key", [
    ('plant.mass="-3 slug"', "plant.mass"),
    ("plant.mass", "plant.mass"),
    ('plant.masss="3 slug"', "plant.masss"),
    ('spec.bandwidth="10 kg"', "spec.bandwidth"),
])
def test_bad_override(capsys, override, key):
    from problems import WORKSHEET

    assert main(["analytic", str(WORKSHEET), "--set", override]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err


def test_override_applies():
    from problems import SLUG, worksheet

    p = worksheet('plant.mass="3000 slug"', "spec.damping=0.9", 'model.mode="worksheet"')
    assert p.plant.mass == pytest.approx(3000 * SLUG)
    assert p.spec.damping == 0.9 and p.mode == "worksheet"
    # bare text without TOML quotes is taken as a string
    assert worksheet("plant.mass=3000 slug").plant.mass == pytest.approx(3000 * SLUG)


# --------------------------------------------------------------------------- issue 14: quantities, ranges, costs, box


def _refused(capsys, argv, key):
    """Exit 2, one line on stderr naming the file, the key and the fix, nothing on stdout."""
    code = main(argv)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == 2, captured.err
    assert len(lines) == 1 and key in lines[0] and "fix:" in lines[0], captured.err
    assert captured.out == ""
    return lines[0]


# Class 3: one number and one unit expression; a frequency only in Hz or as an angle per time.
MISPARSED = [
    ("plant.mass=4192.5 slug 3", "plant.mass"),  # pint would multiply: three times the mass
    ("plant.mass=3 4192.5 slug", "plant.mass"),
    ("plant.mass=1e3 kg 2", "plant.mass"),
    ("plant.mass=2*3 kg", "plant.mass"),
    ("plant.mass=(4192.5) slug", "plant.mass"),
    ("plant.mass=1 kg + 2 kg", "plant.mass"),
    ("plant.mass=4192.5slug3", "plant.mass"),
    ("plant.mass=slug", "plant.mass"),  # no number at all
    ("plant.mass=", "plant.mass"),
    ("spec.damping=0.7 0.7", "spec.damping"),
    ("spec.bandwidth=10 Hz 2", "spec.bandwidth"),
    ("spec.bandwidth=10 kHz/1000", "spec.bandwidth"),
    ("spec.bandwidth=600 1/min", "spec.bandwidth"),  # would be read as 10 rad/s
    ("spec.bandwidth=10 1/hour", "spec.bandwidth"),
    ("spec.bandwidth=0.01 1/ms", "spec.bandwidth"),
    ("spec.bandwidth=10 count/s", "spec.bandwidth"),
    ("spec.bandwidth=10 Hz*rad", "spec.bandwidth"),
    ("spec.bandwidth=10 / s", "spec.bandwidth"),
    ("loop.sensor_bandwidth=500 1/min", "loop.sensor_bandwidth"),
    ("constraints.decay_rate_min=5 1/s", "constraints.decay_rate_min"),
]


@pytest.mark.parametrize("override, key", MISPARSED, ids=[m[0] for m in MISPARSED])
def test_a_quantity_is_one_number_and_one_unit(capsys, override, key):
    from problems import WORKSHEET

    _refused(capsys, ["analytic", str(WORKSHEET), "--set", override], key)


@pytest.mark.parametrize("text, rad_per_s", [
    ("10 Hz", 20 * math.pi), ("0.01 kHz", 20 * math.pi), ("62.5 rad/s", 62.5), ("3600 deg/s", 20 * math.pi),
    ("600 rpm", 20 * math.pi), ("1 turn/s", 2 * math.pi), ("1.5e1 Hz", 30 * math.pi),
])
def test_a_frequency_in_hz_or_angle_per_time_is_exact(text, rad_per_s):
    from problems import worksheet

    assert worksheet(f'spec.bandwidth="{text}"').spec.bandwidth == pytest.approx(rad_per_s, rel=1e-14)


@pytest.mark.parametrize("text, expected", [
    ("4192.5 slug", 4192.5 * 14.593902937206364), ("135000 lb", 135000 * 0.45359237), ("+61e3 kg", 61e3), (".5 t", 500.0),
])
def test_a_well_formed_quantity_is_read_exactly(text, expected):
    from problems import worksheet

    assert worksheet(f'plant.mass="{text}"').plant.mass == pytest.approx(expected, rel=1e-14)


# Class 4: a physically argued range for every key, checked at parse time.
ABSURD = [
    'plant.mass="1e308 kg"', 'plant.mass="1e-300 kg"', 'plant.mass="2e6 kg"', 'plant.stiffness="1e308 N/m"',
    'plant.current_gain="1e308 N/A"', 'plant.nominal_gap="1 km"', 'plant.nominal_gap="1e-20 m"', 'plant.gravity="1e300 m/s^2"',
    'spec.bandwidth="1e12 Hz"', 'spec.bandwidth="1e-12 Hz"', 'scenarios.gust.force="1e308 N"', 'scenarios.gust.horizon="1e7 s"',
    'scenarios.descent.horizon="1e9 s"', 'scenarios.step.horizon="1e-30 s"', 'scenarios.descent.duration="1e-300 s"',
    'loop.delay="1e6 s"', 'loop.coil_time_constant="1e9 s"', 'loop.sensor_bandwidth="1e300 Hz"',
    'limits.coil_ampere_turns="1e300 A_turn"', 'ride.monte_carlo_step="1e-8 s"', 'ride.speed="1e12 m/s"',
    'vehicle.pitch_inertia="1e300 kg*m^2"', 'vehicle.horizon="1e7 s"',
    'uncertainty.mass_max=100.0',
]


@pytest.mark.parametrize("override", ABSURD)
def test_absurd_values_are_refused_at_parse_time(capsys, override):
    from problems import WORKSHEET

    key = override.split("=")[0]
    line = _refused(capsys, ["analytic", str(WORKSHEET), "--set", override], key)
    assert "range" in line


def test_every_key_has_a_range_and_every_shipped_problem_lies_inside():
    import dataclasses
    from pathlib import Path

    from maglev_opt import units as U
    from maglev_opt.problem import SECTIONS, key_range, load_problem

    for path, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            spec = f.metadata["spec"]
            if isinstance(spec.kind, U.Dimension):
                bounds = key_range(f"{path}.{f.name}", spec.kind)
                assert bounds is not None and bounds.low < bounds.high and bounds.why, f"{path}.{f.name}"
                if isinstance(spec.default, float):
                    assert bounds.low <= spec.default <= bounds.high, f"{path}.{f.name} default {spec.default}"
    for problem_file in sorted((Path(__file__).resolve().parent.parent / "problems").glob("*.toml")):
        load_problem(problem_file)  # raises if a shipped value left its range


# Class 4: cost estimates against documented caps, before any simulation.
COSTLY = [
    ('scenarios.gust.horizon="1000 s"', "scenarios.gust.horizon"),
    ('scenarios.descent.horizon="600 s"', "scenarios.descent.horizon"),
    ('ride.monte_carlo_step="1e-5 s"', "ride.monte_carlo_step"),  # 5e5 steps a realization
    ('ride.monte_carlo_runs=20000', "ride.monte_carlo_runs"),  # 1e8 steps in all
    ('vehicle.horizon="900 s"', "vehicle.horizon"),
]


@pytest.mark.parametrize("overrides, key", COSTLY, ids=[c[1] for c in COSTLY])
@pytest.mark.parametrize("command", ["analytic", "tune", "vehicle"])
def test_a_simulation_over_its_cost_cap_is_refused_before_it_starts(capsys, command, overrides, key):
    from problems import WORKSHEET

    sets = sum((["--set", s.strip()] for s in overrides.split(", ")), [])
    line = _refused(capsys, [command, str(WORKSHEET), *sets], key)
    assert "exceed the cap" in line


def test_cost_estimates_count_what_the_simulations_take():
    """The estimate of response samples equals the samples simulate() returns."""
    from maglev_opt.analysis.responses import simulate, worksheet_scenarios
    from maglev_opt.jobs.costs import estimates, response_samples
    from maglev_opt.model.loop_model import loop_model
    from problems import worksheet

    p = worksheet('scenarios.gust.horizon="2.5 s"')
    system = loop_model(p).closed_loop([1.6e-4, 0.025, 28.0, 8.0e6])
    scenarios = worksheet_scenarios(p)
    taken = sum(len(simulate(system, s).t) for s in scenarios.values())
    segments = sum(len(s.times) - 1 for s in scenarios.values())  # each rounds its share of the samples
    estimate = response_samples({k: s.horizon for k, s in scenarios.items()})
    assert abs(estimate - taken) <= segments and taken > 47000
    assert estimates(p)[0].count == estimate


# Class 9: the model box holds the nominal plant, at parse time, for every command.
BOXES = [
    (("uncertainty.mass_min=1.2", "uncertainty.mass_max=1.1"), "uncertainty.mass_min"),
    (("uncertainty.mass_min=1.1", "uncertainty.mass_max=1.2"), "uncertainty.mass_min"),
    (("uncertainty.mass_min=0.5", "uncertainty.mass_max=0.9"), "uncertainty.mass_max"),
    (("uncertainty.mass_min=1.01",), "uncertainty.mass_min"),
    (("uncertainty.mass_max=0.99",), "uncertainty.mass_max"),
]


@pytest.mark.parametrize("overrides, key", BOXES, ids=["reversed", "above-nominal", "below-nominal", "min-above-1", "max-below-1"])
@pytest.mark.parametrize("command", ["tune", "certify", "analytic", "vehicle"])
def test_a_model_box_without_the_nominal_plant_is_refused(capsys, command, overrides, key):
    from problems import WORKSHEET

    _refused(capsys, [command, str(WORKSHEET), *sum((["--set", s] for s in overrides), [])], key)


@pytest.mark.parametrize("key", ["time_step", "segment_steps", "segment_ratio", "window", "frequencies", "hessian"])
def test_a_key_of_the_tuner_on_samples_is_refused_with_what_replaced_it(key, tmp_path, capsys):
    """The tuner reads peaks, not samples: its grid's keys are gone, and a problem file that still has one is told so."""
    from maglev_opt.cli.main import main
    from problems import WORKSHEET

    value = '"0.2 ms"' if key in ("time_step", "window") else "5"
    text = WORKSHEET.read_text().replace("[tune]\n", f"[tune]\n{key} = {value}\n")
    path = tmp_path / "old.toml"
    path.write_text(text)
    assert main(["analytic", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"tune.{key}: no longer a key" in err and "peaks" in err and "remove it" in err
