"""One design resolution (issue #22): ``--design analytic`` and ``--design tuned`` are the same gains in every sub-command.

``tune`` and ``run`` tune the problem's controller (:func:`~maglev_opt.jobs.tune.tune_controller`); ``certify``,
``vehicle`` and ``export`` resolve ``--design`` through :func:`~maglev_opt.jobs.designs.resolve_design`. The test runs
every sub-command on the worksheet's modal controller (four channels) and on problems/closed_form.toml's decentralized
one (the module loop; the worksheet's own decentralized tuning finds no feasible design) and compares the gains each
prints. Every sub-command tunes for itself, in closed-form mode (``tune.closed_form``: each channel's NLP poses the
worksheet's spec; a verified design in a second, and for the modal controller not the same gains as
``--design analytic``, the closed form at each channel's plant).
"""

from __future__ import annotations

import contextlib
import io
import json

import pytest

import maglev_opt as mo
from maglev_opt.cli.main import main
from maglev_opt.jobs import tune as tune_job
from maglev_opt.jobs.designs import resolve_design
from maglev_opt.problem import load_problem
from maglev_opt.vehicle import GAIN_NAMES, channel_set
from problems import ROOT, WORKSHEET

pytestmark = pytest.mark.slow

#: Closed-form tunings and short responses: the gains, not the figures, are under test.
QUICK = ["tune.closed_form=true", 'vehicle.horizon="0.1 s"']
#: structure -> (problem file, overrides)
STRUCTURES = {"modal": (WORKSHEET, []), "decentralized": (ROOT / "problems" / "closed_form.toml", [])}


def _cli(*argv: str) -> tuple[int, dict, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(argv))
    text = out.getvalue()
    return code, (json.loads(text) if text.lstrip().startswith("{") else {}), err.getvalue()


def _sets(overrides: list[str]) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


def _rows(gains: dict, names: tuple[str, ...]) -> list[list[float]]:
    """[Ka, Kv, Ki, Kf] per channel from a JSON gains object: {Ka, ...} (one channel) or {channel: {Ka, ...}}."""
    if len(names) == 1:
        return [[gains[k] for k in GAIN_NAMES]]
    return [[gains[n][k] for k in GAIN_NAMES] for n in names]


@pytest.fixture(scope="module", params=list(STRUCTURES))
def tuned(request):
    """(problem file, overrides, the tuning as the library gives it)."""
    path, overrides = STRUCTURES[request.param]
    overrides = overrides + QUICK
    result = tune_job.tune_controller(load_problem(path, overrides))
    assert result.ok, result.status
    return path, overrides, result


def test_tuned_is_one_design_in_every_sub_command(tuned, tmp_path):
    path, overrides, result = tuned
    problem = load_problem(path, overrides)
    expected = [list(g) for g in result.design.gains]
    names = result.design.names
    sets = _sets(overrides)

    code, tune, err = _cli("tune", str(path), *sets, "--json")
    assert code == 0, err
    assert _rows({n: c["gains"] for n, c in tune["channels"].items()} if len(names) > 1 else tune["gains"], names) == expected

    code, cert, err = _cli("certify", str(path), *sets, "--design", "tuned", "--json")
    assert code == 0, err
    certified = [cert["gains"]] if len(names) == 1 else [c["gains"] for c in cert["channels"].values()]
    assert [[g[k] for k in GAIN_NAMES] for g in certified] == expected

    code, veh, err = _cli("vehicle", str(path), *sets, "--design", "tuned", "--json")
    assert veh, err
    assert _rows(veh["gains"], names) == expected and veh["design"] == "tuned"

    # run's tune stage (the stages after it are not what is compared), through the library (the CLI's run is its wrapper)
    mo.run(problem, tmp_path / "run", progress=False, settings=mo.RunSettings(stages=("analytic", "tune")))
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    tuned_run = summary["tune"]
    assert _rows({n: c["gains"] for n, c in tuned_run["channels"].items()} if len(names) > 1 else tuned_run["gains"], names) == expected
    assert resolve_design(problem, "tuned").gains == result.design.gains
    if len(names) > 1:  # a tuned design that is not the analytic one: the comparison tells the two apart
        assert result.design.gains != resolve_design(problem, "analytic").gains


@pytest.mark.parametrize("structure", list(STRUCTURES))
def test_analytic_is_one_design_in_every_sub_command(structure):
    """The closed form at each channel's plant: what tune shows beside each channel, and what certify and vehicle take."""
    path, overrides = STRUCTURES[structure]
    overrides = overrides + QUICK
    problem = load_problem(path, overrides)
    controller = resolve_design(problem, "analytic")
    expected = [list(g) for g in controller.gains]
    names = channel_set(problem).names
    sets = _sets(overrides)
    code, cert, err = _cli("certify", str(path), *sets, "--design", "analytic", "--json")
    assert code == 0, err
    certified = [cert["gains"]] if len(names) == 1 else [c["gains"] for c in cert["channels"].values()]
    assert [[g[k] for k in GAIN_NAMES] for g in certified] == expected
    code, veh, err = _cli("vehicle", str(path), *sets, "--json")  # analytic is the default
    assert _rows(veh["gains"], names) == expected and veh["design"] == "analytic"
    # maglev-opt analytic prints the module loop's closed form: the decentralized controller's one channel
    code, analytic, err = _cli("analytic", str(path), *sets, "--json")
    module = resolve_design(load_problem(path, [*overrides, 'controller.structure="decentralized"']), "analytic")
    assert [[analytic["gains"][k] for k in GAIN_NAMES]] == [list(g) for g in module.gains]


def test_the_committed_run_shows_the_same_closed_forms():
    """results/worksheet (a modal problem): its vehicle stage's analytic_modal design is resolve_design's analytic, and its
    analytic design the module loop's closed form on every module."""
    summary = json.loads((ROOT / "results" / "worksheet" / "summary.json").read_text())
    problem = load_problem(WORKSHEET)
    own = resolve_design(problem, "analytic")
    assert _rows(summary["vehicle"]["analytic_modal"]["gains"], own.names) == [list(g) for g in own.gains]
    for name, row in zip(own.names, own.gains):
        assert [summary["tune"]["channels"][name]["analytic"][k] for k in GAIN_NAMES] == list(row)
    module = resolve_design(load_problem(WORKSHEET, ['controller.structure="decentralized"']), "analytic")
    assert [summary["vehicle"]["analytic"]["gains"][k] for k in GAIN_NAMES] == list(module.gains[0])
