"""Faults around the work never cost a result: --out checked first, exit 3 with the JSON when writing fails later,
unstable closed forms exit 1, argparse errors and bugs in one line, no RuntimeWarning on stderr (issue 14)."""

from __future__ import annotations

import errno
import json

import pytest

from maglev_opt.cli import main as cli
from maglev_opt.cli.main import main
from problems import ROOT, WORKSHEET

VEHICLE = ROOT / "problems" / "vehicle.toml"
SWEEP = ROOT / "problems" / "sweep.toml"
COMMANDS = {"analytic": WORKSHEET, "tune": WORKSHEET, "certify": WORKSHEET, "vehicle": VEHICLE, "run": WORKSHEET, "sweep": SWEEP}


def _one_line(captured) -> str:
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err
    return lines[0]


# Class 1: an --out that cannot be written is refused before any work.
def _bad_outs(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    return {"is-a-file": afile, "under-a-file": afile / "sub" / "deeper", "in-proc": "/proc/maglev-opt-test"}


@pytest.mark.parametrize("where", ["is-a-file", "under-a-file", "in-proc"])
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_an_unwritable_out_is_refused_before_any_work(tmp_path, capsys, monkeypatch, command, where):
    monkeypatch.setattr(cli, "load_study_problem", lambda args: pytest.fail("the problem was loaded: work began"))
    out = _bad_outs(tmp_path)[where]
    assert main([command, str(COMMANDS[command]), "--out", str(out), "--json"]) == 2
    captured = capsys.readouterr()
    line = _one_line(captured)
    assert f"--out {out}" in line and "fix:" in line and captured.out == ""
    assert not (tmp_path / "afile" / "sub").exists()


def _timeless(tree):
    """A result without its wall-clock fields (solver times differ from run to run)."""
    if isinstance(tree, dict):
        return {k: _timeless(v) for k, v in tree.items() if "time" not in k}
    if isinstance(tree, list):
        return [_timeless(v) for v in tree]
    return tree


@pytest.mark.parametrize("command, fault", [("analytic", errno.ENOSPC), ("analytic", errno.EACCES), ("analytic", errno.EROFS),
                                            ("certify", errno.ENOSPC)])
def test_a_write_that_fails_after_the_work_prints_the_json_and_exits_3(tmp_path, capsys, monkeypatch, command, fault):
    assert main([command, str(WORKSHEET), "--json"]) == 0
    reference = _timeless(json.loads(capsys.readouterr().out))

    def full(*args, **kwargs):
        raise OSError(fault, "injected")

    monkeypatch.setattr(cli, "write_summary", full)
    assert main([command, str(WORKSHEET), "--out", str(tmp_path / "o")]) == 3  # not --json: the JSON comes anyway
    captured = capsys.readouterr()
    assert _timeless(json.loads(captured.out)) == reference
    line = _one_line(captured)
    assert "cannot write" in line and "stdout" in line and "fix:" in line


def test_a_design_failure_whose_write_fails_still_prints_its_result(tmp_path, capsys, monkeypatch):
    from types import SimpleNamespace

    from maglev_opt.errors import DesignFailure

    def failing(args):
        raise DesignFailure("not verified", {"status": "not_verified", "objective": 1.5})

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "injected")

    args = SimpleNamespace(out=tmp_path / "o", json=False, handler=failing)
    monkeypatch.setattr(cli, "write_summary", full)
    monkeypatch.setattr(cli, "build_parser", lambda: SimpleNamespace(parse_args=lambda argv: args))
    assert main([]) == 3
    captured = capsys.readouterr()
    assert json.loads(captured.out) == {"status": "not_verified", "objective": 1.5}
    assert "design failure" in _one_line(captured)


def test_the_exit_codes_are_documented():
    readme = (ROOT / "README.md").read_text()
    for code, meaning in ((3, "could not be written"), (4, "internal error")):
        assert f"| {code} |" in readme and meaning in readme


# Class 2: an unstable closed form is a design failure in analytic, as in run.
@pytest.mark.parametrize("bandwidth", ["80 Hz", "100 Hz", "500 rad/s", "1000 rad/s"])
def test_an_unstable_closed_form_exits_1_with_its_numbers(capsys, bandwidth):
    assert main(["analytic", str(WORKSHEET), "--json", "--set", f'spec.bandwidth="{bandwidth}"']) == 1
    captured = capsys.readouterr()
    result = json.loads(captured.out)  # the numbers are still delivered
    assert max(p["re"] for p in result["closed_loop_poles"]) == result["spectral_abscissa"] > 0
    line = _one_line(captured)
    assert "unstable" in line and f"{result['spectral_abscissa']:.4g}" in line


@pytest.mark.parametrize("bandwidth", ["5 Hz", "10 Hz", "20 Hz"])
def test_a_stable_closed_form_exits_0(capsys, bandwidth):
    assert main(["analytic", str(WORKSHEET), "--json", "--set", f'spec.bandwidth="{bandwidth}"']) == 0
    assert json.loads(capsys.readouterr().out)["spectral_abscissa"] < 0


# Class 8: every usage error in one line.
USAGE = [
    ["sweep", str(SWEEP), "--workers", "two"],
    ["run", str(WORKSHEET), "--workers", "1.5"],
    ["vehicle", str(VEHICLE), "--design"],
    ["sweep", str(SWEEP), "--executor", "mpi"],
    ["fly", str(WORKSHEET)],
    ["analytic", str(WORKSHEET), "--frobnicate"],
    ["analytic"],
    [],
    ["keys", "extra"],
    ["tune", str(WORKSHEET), "--set"],
    ["certify", str(WORKSHEET), "--design"],
]


@pytest.mark.parametrize("argv", USAGE, ids=[" ".join(a[:1] + a[2:]) or "nothing" for a in USAGE])
def test_argparse_errors_are_one_line_with_the_fix(capsys, argv):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    captured = capsys.readouterr()
    line = _one_line(captured)
    assert line.startswith("maglev-opt") and "error:" in line and "fix: see maglev-opt" in line and "--help" in line
    assert "usage:" not in captured.err and captured.out == ""


@pytest.mark.parametrize("command", ["certify", "vehicle", "export"])
def test_a_missing_design_file_is_one_line_exit_2_in_every_sub_command(capsys, command, tmp_path):
    """``--design FILE`` is read by the one design resolution: the same message from every sub-command that takes it."""
    argv = [command, str(VEHICLE), "--design", "x.json"] + (["--out", str(tmp_path / "o")] if command == "export" else [])
    assert main(argv) == 2
    line = _one_line(capsys.readouterr())
    assert line == ("maglev-opt: error: --design x.json: no such file and not 'analytic' or 'tuned'; fix: use --design analytic, "
                    "--design tuned or --design FILE.json (the JSON that analytic --json or tune --json prints)")


def test_a_bug_is_one_line_and_exit_4(capsys, monkeypatch):
    import maglev_opt.cli.analytic as analytic

    monkeypatch.setattr(analytic, "analytic_study", lambda problem: 1 / 0)
    assert main(["analytic", str(WORKSHEET)]) == 4
    line = _one_line(capsys.readouterr())
    assert "internal error: ZeroDivisionError" in line and "MAGLEV_OPT_TRACEBACK=1" in line


def test_a_bug_in_a_pool_worker_exits_4_with_the_workers_traceback_in_out(tmp_path, capsys, monkeypatch):
    """The modal channels tune in forked workers: a crash there is an internal error (exit 4), never a design
    failure, and --out keeps the whole traceback, the worker's own frames included."""
    from maglev_opt.design import tuning

    def broken(self, *args, **kwargs):
        raise RuntimeError("lam_x0 has mismatching shape")

    monkeypatch.setattr(tuning.Tuner, "solve", broken)
    assert main(["tune", str(WORKSHEET), "--out", str(tmp_path)]) == 4
    line = _one_line(capsys.readouterr())
    assert "internal error: RuntimeError: lam_x0 has mismatching shape" in line and "traceback.txt" in line
    saved = (tmp_path / "traceback.txt").read_text()
    assert "in broken" in saved and "tune_channel" in saved  # the worker's frames, not only the parent's re-raise


def test_no_runtime_warning_reaches_stderr(capsys, monkeypatch, recwarn):
    """A numpy overflow inside the work (as scipy's expm of an unstable loop raises) is not a message for the user."""
    import numpy as np

    import maglev_opt.cli.analytic as analytic

    study = analytic.analytic_study

    def overflowing(problem):
        assert np.isinf(np.exp(np.float64(1000.0)))  # RuntimeWarning: overflow encountered in exp
        return study(problem)

    monkeypatch.setattr(analytic, "analytic_study", overflowing)
    with np.errstate(over="warn"):
        assert main(["analytic", str(WORKSHEET), "--json"]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and json.loads(captured.out)["spectral_abscissa"] < 0
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_run_whose_folder_fails_mid_study_prints_the_stages_done_and_exits_3(tmp_path, capsys, monkeypatch):
    import maglev_opt.jobs.run as job

    monkeypatch.setattr(job, "STAGES", ("analytic",))  # the first stage is enough to have work to lose
    real = job.RunStudy.write_summary

    def failing(self):
        if self.result.analytic is not None:  # the stage's result exists: now the disk fills
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self)

    monkeypatch.setattr(job.RunStudy, "write_summary", failing)
    assert main(["run", str(WORKSHEET), "--out", str(tmp_path / "o")]) == 3
    captured = capsys.readouterr()
    done = json.loads(captured.out)
    assert done["analytic"]["gains"]["Ka"] == pytest.approx(1.5865931593000176e-04, rel=1e-12)  # the closed form (tune --json)
    line = captured.err.strip().splitlines()[-1]
    assert "cannot write the results" in line and "No space left" in line and "fix:" in line


@pytest.mark.parametrize("name", ["../../escape", "a/b", "..", "."])
@pytest.mark.parametrize("command", ["run", "sweep"])
def test_a_problem_name_that_is_not_a_folder_name_is_refused(tmp_path, capsys, monkeypatch, command, name):
    monkeypatch.chdir(tmp_path)
    assert main([command, str(COMMANDS[command]), "--set", f'problem.name="{name}"']) == 2
    line = _one_line(capsys.readouterr())
    assert "problem.name" in line and "fix:" in line
    assert not any(tmp_path.iterdir())  # nothing written anywhere


@pytest.mark.parametrize("flags", [["--workers", "0"], ["--workers", "-1"], ["--workers", "100000"], ["--workers", "max+1"],
                                   ["--scheduler", "tcp://127.0.0.1:1"]], ids=["zero", "negative", "fork-bomb", "max+1", "scheduler"])
@pytest.mark.parametrize("command", ["run", "sweep"])
def test_bad_executor_flags_are_one_line_before_any_work(tmp_path, capsys, monkeypatch, command, flags):
    from maglev_opt.sweep import max_workers

    monkeypatch.setattr(cli, "load_study_problem", lambda args: pytest.fail("the problem was loaded: work began"))
    flags = [str(max_workers() + 1) if f == "max+1" else f for f in flags]
    assert main([command, str(COMMANDS[command]), "--out", str(tmp_path / "o"), *flags]) == 2
    line = _one_line(capsys.readouterr())
    assert ("--workers" in line or "--scheduler" in line) and "fix:" in line
    assert not (tmp_path / "o").exists()
