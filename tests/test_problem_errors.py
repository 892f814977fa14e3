"""Malformed problem files: each gives exit 2 and one line naming the file and the key, never a traceback."""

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
