"""Command-line conventions (issue #31, item 6): --version, --quiet everywhere, keys --json, usage errors that point at
the sub-command's own help, and one description of --resume."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from importlib.metadata import version

import pytest

from maglev_opt.cli.main import RESUME_HELP, build_parser, main
from maglev_opt.problem import schema_reference
from problems import ROOT, WORKSHEET

COMMANDS = ("run", "analytic", "tune", "certify", "vehicle", "sweep", "export", "keys")


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def _usage_error(capsys, argv: list[str]) -> str:
    """The one stderr line of a usage error (exit 2, nothing on stdout)."""
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert captured.out == "" and "Traceback" not in captured.err and "usage:" not in captured.err
    return lines[0]


# --------------------------------------------------------------------------- --version


def test_version_prints_the_installed_version(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out == f"maglev-opt {version('maglev-opt')}\n"


def test_version_in_a_process_imports_no_numerics():
    probe = ("import sys\nfrom maglev_opt.cli.main import main\ntry:\n    main(['--version'])\nexcept SystemExit as e:\n"
             "    code = e.code\nprint(code, sorted({m.split('.')[0] for m in sys.modules} & {'numpy', 'scipy', 'pint', 'casadi', 'matplotlib'}))")
    done = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == [f"maglev-opt {version('maglev-opt')}", "0 []"]


# --------------------------------------------------------------------------- --quiet and keys --json


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_takes_quiet(command):
    parsers = _subparsers(build_parser())
    assert set(parsers) == set(COMMANDS)
    assert "--quiet" in parsers[command]._option_string_actions


def test_keys_json_is_the_schema_reference(capsys):
    assert main(["keys", "--json", "--quiet"]) == 0
    rows = json.loads(capsys.readouterr().out)
    reference = schema_reference()
    assert isinstance(rows, list) and [r["key"] for r in rows] == [r["key"] for r in reference]
    for row, ref in zip(rows, reference):
        assert set(row) == {"key", "unit", "default", "required", "doc"}
        assert row["unit"] == ref["unit"] and row["doc"] == ref["doc"]  # SI units, as keys prints them
        assert row["required"] is (ref["default"] == "required")
        if ref["default"] in ("required", "-"):
            assert row["default"] is None
        else:
            assert row["default"] == (list(ref["default"]) if isinstance(ref["default"], tuple) else ref["default"])
    by_key = {r["key"]: r for r in rows}
    assert by_key["plant.mass"] == {**by_key["plant.mass"], "unit": "kg", "default": None, "required": True}
    assert by_key["constraints.phase_margin"]["unit"] == "rad" and by_key["constraints.phase_margin"]["default"] == 0.0


def test_keys_json_and_markdown_exclude_each_other(capsys):
    line = _usage_error(capsys, ["keys", "--json", "--markdown"])
    assert line.startswith("maglev-opt keys: error:") and line.endswith("fix: see maglev-opt keys --help")


# --------------------------------------------------------------------------- usage errors


@pytest.mark.parametrize("command", ("tune", "analytic", "certify", "vehicle", "sweep", "export", "run", "keys"))
def test_an_unknown_flag_points_at_the_sub_commands_help(capsys, command):
    assert _usage_error(capsys, [command, "--bogus"]) == \
        f"maglev-opt {command}: error: unrecognized arguments: --bogus; fix: see maglev-opt {command} --help"


def test_an_unknown_flag_after_the_problem_is_the_sub_commands(capsys):
    assert _usage_error(capsys, ["tune", str(WORKSHEET), "--bogus", "--json"]) == \
        "maglev-opt tune: error: unrecognized arguments: --bogus; fix: see maglev-opt tune --help"


def test_a_missing_argument_points_at_the_sub_commands_help(capsys):
    assert _usage_error(capsys, ["tune"]) == \
        "maglev-opt tune: error: the following arguments are required: PROBLEM; fix: see maglev-opt tune --help"
    line = _usage_error(capsys, ["certify", str(WORKSHEET), "--design"])
    assert line.startswith("maglev-opt certify: error: argument --design") and line.endswith("see maglev-opt certify --help")


def test_an_abbreviated_flag_is_no_unknown_flag(capsys):
    # --wor is argparse's abbreviation of --workers: the error is the missing PROBLEM, not an unknown flag.
    assert "required: PROBLEM" in _usage_error(capsys, ["sweep", "--wor", "2"])


def test_a_top_level_error_points_at_the_top_level_help(capsys):
    assert _usage_error(capsys, ["--bogus", "tune", str(WORKSHEET)]) == \
        "maglev-opt: error: unrecognized arguments: --bogus; fix: see maglev-opt --help"
    assert _usage_error(capsys, ["tunes"]).startswith("maglev-opt: error: argument COMMAND: invalid choice: 'tunes'")


def test_a_usage_error_in_a_process_is_one_line_and_exit_2():
    done = subprocess.run([sys.executable, "-m", "maglev_opt", "tune", "--bogus"], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr == "maglev-opt tune: error: unrecognized arguments: --bogus; fix: see maglev-opt tune --help\n"


# --------------------------------------------------------------------------- --resume


def test_run_and_sweep_describe_resume_alike():
    parsers = _subparsers(build_parser())
    for command in ("run", "sweep"):
        assert parsers[command]._option_string_actions["--resume"].help == RESUME_HELP
    for needed in ("run keeps the stages", ".run-state.pickle", "sweep.sqlite", "exit 2", "problem"):
        assert needed in RESUME_HELP
    assert "%" not in RESUME_HELP  # argparse formats help with %
