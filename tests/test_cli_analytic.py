"""`maglev-opt analytic` end to end into tmp_path."""

import json
import subprocess
import sys

import pytest

from maglev_opt.cli.main import main
from problems import FT, IDEAL_LOOP, INCH, KA_TURN, WORKSHEET

IDEAL = [a for o in IDEAL_LOOP for a in ('--set', o)]


def run_json(capsys, *args):
    code = main(["analytic", str(WORKSHEET), "--json", *args])
    out = capsys.readouterr().out
    return code, json.loads(out)


def test_json_keys_and_si(capsys):
    code, r = run_json(capsys, *IDEAL)
    assert code == 0
    for k in ("status", "mode", "units", "gains", "closed_loop_poles", "scenarios", "corrections"):
        assert k in r
    assert r["status"] == "closed_form" and r["mode"] == "physics"
    assert set(r["gains"]) >= {"Ka", "Kv", "Ki", "Kf", "omega_z", "omega_ol"}
    assert r["units"]["gains"]["Kf"] == "A/m"
    assert r["gains"]["Kf"] * FT / KA_TURN == pytest.approx(2463.17534, abs=1e-5)  # SI A/m
    assert r["scenarios"]["gust"]["peak_gap_error"] / INCH == pytest.approx(0.00142, abs=5e-6)
    assert len(r["corrections"]) == 3
    assert all(set(p) == {"re", "im"} for p in r["closed_loop_poles"])


def test_worksheet_mode_lists_no_corrections(capsys):
    code, r = run_json(capsys, "--set", 'model.mode="worksheet"')
    assert code == 0 and r["mode"] == "worksheet" and r["corrections"] == []
    assert r["scenarios"]["gust"]["peak_gap_error"] / INCH == pytest.approx(0.0038, abs=5e-5)


def test_out_writes_summary_and_figures(tmp_path, capsys):
    assert main(["analytic", str(WORKSHEET), "--out", str(tmp_path), *IDEAL]) == 0
    text = capsys.readouterr().out
    assert "2463.18 kA_turn/ft" in text and "0.00142013 in" in text  # display units
    names = {p.name for p in tmp_path.iterdir()}
    assert {"summary.json", "problem.toml", "pole_zero_map.png", "pole_zero_map.svg", "responses.png", "responses.svg"} <= names
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "closed_form"
    assert (tmp_path / "pole_zero_map.png").stat().st_size > 5000


def test_design_failure_exits_1(capsys):
    code = main(["analytic", str(WORKSHEET), "--set", "spec.damping=5.0", "--set", 'spec.bandwidth="0.5 Hz"'])
    assert code == 1
    assert "no closed-form design" in capsys.readouterr().err


def test_console_script_no_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant]\nmass = 3\n[spec]\ndamping = 0.7\nbandwidth = \"10 Hz\"\n")
    proc = subprocess.run([sys.executable, "-m", "maglev_opt", "analytic", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "plant.mass" in proc.stderr
