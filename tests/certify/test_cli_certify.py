"""``maglev-opt certify`` end to end: exit codes 0/1/2, the JSON keys, and every number checked independently."""

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from maglev_opt.certify import hinf_norm_grid, verify_common_lyapunov_exact, verify_lyapunov_exact
from maglev_opt.certify.polytope import LoopFamily, UncertaintyBox
from maglev_opt.cli.main import main
from maglev_opt.model.loop_model import loop_model
from maglev_opt.problem import load_problem

ROOT = Path(__file__).resolve().parents[2]
WORKSHEET = str(ROOT / "problems" / "worksheet.toml")
CLOSED_FORM = str(ROOT / "problems" / "closed_form.toml")
#: The worksheet's module loop alone: the decentralized controller, one channel (the file's own is modal, four channels).
DECENTRALIZED = ("--set", 'controller.structure="decentralized"')


def _run(*argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["certify", *argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def worksheet_json(tmp_path_factory):
    out_dir = tmp_path_factory.mktemp("certify")
    code, out, err = _run(WORKSHEET, *DECENTRALIZED, "--json", "--out", str(out_dir))
    return code, json.loads(out), err, out_dir


def _system(problem_path, gains, *overrides):
    problem = load_problem(problem_path, list(overrides))
    return loop_model(problem), loop_model(problem).closed_loop([gains[k] for k in ("Ka", "Kv", "Ki", "Kf")])


def test_worksheet_certified_exit_0_and_keys(worksheet_json):
    code, d, err, out_dir = worksheet_json
    assert code == 0 and err == ""
    for key in ("certified", "status", "decay_rate", "spectral_abscissa", "hinf", "robust", "verification", "solver",
                "design", "gains", "units"):
        assert key in d, key
    assert d["certified"] is True and d["status"] == "certified" and "offending_eigenvalue" not in d
    assert set(d["hinf"]) == {"gust_to_gap", "guideway_to_coil"}
    for h in d["hinf"].values():
        assert {"bound", "exact"} <= set(h)
    assert {"box", "decay_rate", "vertices", "largest_box"} <= set(d["robust"])
    assert d["verification"]["method"] == "exact-rational" and d["verification"]["margin"] > 0
    assert d["solver"]["name"] == "CLARABEL" and d["solver"]["status"] and d["solver"]["time_s"] > 0
    assert d["units"]["hinf"] == {"gust_to_gap": "m/N", "guideway_to_coil": "A/m", "peak_frequency": "rad/s"}
    assert json.loads((out_dir / "summary.json").read_text()) == d
    assert (out_dir / "problem.toml").exists()


def test_decay_rate_matches_the_eigenvalues(worksheet_json):
    _, d, _, _ = worksheet_json
    _, system = _system(WORKSHEET, d["gains"])
    alpha = -float(np.max(np.linalg.eigvals(system.A).real))
    assert d["spectral_abscissa"] == pytest.approx(-alpha, rel=1e-12)
    assert d["decay_rate"] <= alpha and (alpha - d["decay_rate"]) / alpha <= 1e-6
    # the reported P re-verifies on an independently built A
    assert verify_lyapunov_exact(system.A, np.array(d["nominal"]["P"]), d["decay_rate"]).passed
    assert d["verification"]["rounding"]["nominal"]["covered"] is True


def test_hinf_bounds_against_exact_and_grid(worksheet_json):
    _, d, _, _ = worksheet_json
    _, system = _system(WORKSHEET, d["gains"])
    for name, (out, inp) in {"gust_to_gap": ("gap_error", "Fd"), "guideway_to_coil": ("coil_ampere_turns", "g")}.items():
        h = d["hinf"][name]
        ch = system.channel(out, inp)
        grid = hinf_norm_grid(ch.A, ch.B, ch.C, ch.D)  # attained values: a lower bound found without the Hamiltonian
        assert h["certified"] and h["verification"]["passed"]
        assert h["bound"] >= h["exact"] >= grid * (1 - 1e-9)
        assert (h["bound"] - h["exact"]) / h["exact"] <= 1e-4
        assert (h["exact"] - grid) / h["exact"] <= 1e-3


def test_robust_box_vertices_and_sampled_points(worksheet_json):
    _, d, _, _ = worksheet_json
    model, _ = _system(WORKSHEET, d["gains"])
    r = d["robust"]
    assert r["box"]["factors"]["mass"] == [0.8, 1.1] and r["box"]["factors"]["stiffness"] == [0.9, 1.1]
    box = UncertaintyBox(*[tuple(r["box"]["factors"][k]) for k in ("mass", "stiffness", "current_gain", "coil_time_constant")])
    family = LoopFamily(model, [d["gains"][k] for k in ("Ka", "Kv", "Ki", "Kf")])
    poly = family.polytope(box)
    assert len(poly.vertices) == r["n_vertices"] == len(r["vertices"]) == 4
    assert verify_common_lyapunov_exact(list(poly.vertices), np.array(r["P"]), r["decay_rate"]).passed
    for f in box.sample(100, seed=21):
        assert float(np.max(np.linalg.eigvals(family.matrix(f)).real)) <= -r["decay_rate"]
    assert r["largest_box"]["status"] == "certified" and r["largest_box"]["scale"] >= 1.0


def test_text_report_names_the_box(capsys):
    code, out, err = _run(CLOSED_FORM, *sum((["--set", s] for s in ("uncertainty.mass_min=0.8", "uncertainty.mass_max=1.1",
                                                                     "uncertainty.stiffness=0.1", "uncertainty.current_gain=0.1")), []))
    assert code == 0, err
    assert "CERTIFIED" in out and "NOT CERTIFIED" not in out
    assert "mass 3354 slug .. 4611.75 slug (0.8..1.1 x)" in out
    assert "Kz (gap) 3034800 lbf/ft .. 3709200 lbf/ft (0.9..1.1 x)" in out
    assert "largest box" in out and "certified:" in out


def _gains_file(tmp_path, **change):
    from maglev_opt.jobs.analytic import analytic_study

    gains = analytic_study(load_problem(WORKSHEET)).design.gains.to_dict()
    gains.update(change)
    path = tmp_path / "gains.json"
    path.write_text(json.dumps({"gains": gains, "other": "ignored"}))
    return path


@pytest.mark.parametrize("change", [{"Kf": -8081283.921869115}, {"Ki": 5.0e4}])
def test_unstable_gains_exit_1_and_name_the_eigenvalue(tmp_path, change):
    path = _gains_file(tmp_path, **change)
    code, out, err = _run(WORKSHEET, *DECENTRALIZED, "--design", str(path), "--json", "--out", str(tmp_path / "o"))
    assert code == 1
    d = json.loads(out)
    assert d["certified"] is False and d["status"] == "not_certified" and "nominal" in d["failed"]
    gains = json.loads(path.read_text())["gains"]
    _, system = _system(WORKSHEET, gains)
    ev = np.linalg.eigvals(system.A)
    z = ev[np.argmax(ev.real)]
    assert z.real > 0
    assert d["offending_eigenvalue"]["re"] == pytest.approx(z.real, rel=1e-9)
    assert abs(d["offending_eigenvalue"]["im"]) == pytest.approx(abs(z.imag), rel=1e-9, abs=1e-9)
    assert d["decay_rate"] is None and d["hinf"]["gust_to_gap"]["bound"] is None
    assert f"{z.real:.6g}" in err and "offending eigenvalue" in err
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["offending_eigenvalue"] == d["offending_eigenvalue"]
    code, text, _ = _run(WORKSHEET, *DECENTRALIZED, "--design", str(path))
    assert code == 1 and "NOT CERTIFIED" in text and f"offending eigenvalue (nominal): {z.real:.6g}" in text


def test_bad_input_exit_2_one_line(tmp_path):
    no_gains = tmp_path / "no_gains.json"
    no_gains.write_text(json.dumps({"status": "closed_form"}))
    bad_key = tmp_path / "bad_key.json"
    bad_key.write_text(json.dumps({"gains": {"Ka": 1e-4, "Kv": 0.02, "Ki": 28.0, "Kf": "lots"}}))
    not_json = tmp_path / "not.json"
    not_json.write_text("{gains: 1")
    cases = [
        ((WORKSHEET, "--design", str(tmp_path / "missing.json")), ["missing.json", "no such file", "fix:"]),
        ((WORKSHEET, "--design", "optimal"), ["--design optimal", "fix: use --design analytic"]),
        ((WORKSHEET, *DECENTRALIZED, "--design", str(no_gains)), ["no_gains.json", "gains", "fix:"]),
        ((WORKSHEET, *DECENTRALIZED, "--design", str(bad_key)), ["bad_key.json", "gains.Kf", "fix:"]),
        ((WORKSHEET, "--design", str(not_json)), ["not.json", "not valid JSON", "fix:"]),
        ((str(tmp_path / "nothere.toml"),), ["nothere.toml", "no such problem file", "fix:"]),
        ((WORKSHEET, "--set", "uncertainty.mass_min=-1"), ["uncertainty.mass_min", "fix:"]),
    ]
    for argv, needles in cases:
        code, out, err = _run(*argv)
        assert code == 2, (argv, err)
        assert out == "" and err.count("\n") == 1 and "Traceback" not in err, err
        assert err.startswith("maglev-opt: error: ")
        for n in needles:
            assert n in err, (n, err)


@pytest.mark.parametrize("structure", ["decentralized", "modal"])
def test_tuned_design_failure_exit_1(monkeypatch, structure):
    """A tuning that found no feasible design (every modal channel's, or the decentralized one) is a design failure, never certified."""
    from maglev_opt.design import tuning

    def failed(self, *a, **k):
        return tuning.TuneResult(tuning.TuneStatus.NO_FEASIBLE_DESIGN_FOUND, None, None, [], {}, {}, {}, [])

    monkeypatch.setattr(tuning.Tuner, "__init__", lambda self, problem, **k: None)
    monkeypatch.setattr(tuning.Tuner, "solve", failed)
    code, out, err = _run(WORKSHEET, "--design", "tuned", "--set", f"controller.structure={structure}")
    assert code == 1 and "the tuned design is no_feasible_design_found" in err


def test_a_modal_file_needs_every_channel(tmp_path):
    one = tmp_path / "one.json"
    one.write_text(json.dumps({"gains": {"Ka": 1e-4, "Kv": 0.02, "Ki": 28.0, "Kf": 8e6}}))
    code, out, err = _run(WORKSHEET, "--design", str(one))
    assert code == 2 and out == "" and err.count("\n") == 1
    assert "one.json: channels.heave.gains: missing" in err and "heave, sway, pitch, yaw" in err


def test_tuned_closed_form_design_certified():
    code, out, err = _run(CLOSED_FORM, "--design", "tuned", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["design"] == "tuned" and d["certified"]
    assert d["gains"]["Ki"] == pytest.approx(28.360066661, rel=1e-6)  # the closed form's optimum
