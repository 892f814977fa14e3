"""The library (``import maglev_opt as mo``): the README's Python session verbatim, and each function on cheap settings."""

from __future__ import annotations

import inspect
import json
import math
import pkgutil
import re
import shutil
import subprocess
import sys
import tempfile

import numpy as np
import pytest

import maglev_opt as mo
from maglev_opt.errors import ProblemError
from maglev_opt.problem import load_problem
from problems import ROOT, WORKSHEET

README = ROOT / "README.md"
SESSION = re.compile(r"<!-- api-session -->(.*?)<!-- /api-session -->", re.DOTALL)
BLOCK = re.compile(r"```python\n(.*?)```", re.DOTALL)
DECENTRALIZED = {"controller.structure": "decentralized"}
PNG = b"\x89PNG\r\n\x1a\n"


def readme_session() -> str:
    """The Python code of the README's session: every ```python block between the session's markers, in order."""
    found = SESSION.findall(README.read_text(encoding="utf-8"))
    assert len(found) == 1, "README.md needs one <!-- api-session --> ... <!-- /api-session --> section"
    blocks = BLOCK.findall(found[0])
    assert blocks, "the README's session has no ```python block"
    return "\n".join(blocks)


@pytest.fixture(scope="module")
def decentralized():
    return load_problem(WORKSHEET, values=DECENTRALIZED)


@pytest.fixture(scope="module")
def modal():
    return load_problem(WORKSHEET)


# --------------------------------------------------------------------------- the README


@pytest.mark.slow
def test_the_readme_session_runs_verbatim(tmp_path, monkeypatch):
    """The README's notebook session, exactly as printed, in a scratch directory with a copy of problems/.

    Its temporary folder is made under this test's own (``tempfile.tempdir``), so the test sees what it wrote
    there, and that it wrote nothing into the directory it ran in (the repository's root, for a reader)."""
    from maglev_opt.jobs.run_result import DesignCertificate
    from maglev_opt.jobs.tune import ControllerTuneResult

    work, temporary = tmp_path / "work", tmp_path / "tmp"
    temporary.mkdir()
    shutil.copytree(ROOT / "problems", work / "problems")
    before = sorted(p.relative_to(work) for p in work.rglob("*"))
    monkeypatch.chdir(work)
    monkeypatch.setattr(tempfile, "tempdir", str(temporary))
    namespace: dict = {"__name__": "__readme__"}
    exec(compile(readme_session(), str(README), "exec"), namespace)
    tuned = [v for v in namespace.values() if isinstance(v, ControllerTuneResult)]
    certificates = [v for v in namespace.values() if isinstance(v, DesignCertificate)]
    assert tuned and all(t.ok and t.design is not None for t in tuned), "the session tunes a verified design"
    assert certificates and all(c.certified for c in certificates), "the session certifies its design"
    plots = sorted(temporary.rglob("*.png"))
    assert plots, "the session plots a response to a PNG file in its temporary folder"
    assert all(p.read_bytes()[:8] == PNG for p in plots)
    assert sorted(p.relative_to(work) for p in work.rglob("*")) == before, "the session wrote into the directory it ran in"


def test_the_readme_session_uses_the_api_it_documents():
    code = readme_session()
    for name in ("mo.load_problem", "mo.closed_form", "mo.tune", "mo.certify_design", "mo.simulate", ".plot("):
        assert name in code


def test_the_readme_session_writes_only_into_a_temporary_folder():
    """Every file the session writes (its plots) goes into a folder of ``tempfile``'s, never the working directory."""
    code = readme_session()
    assert "tempfile.mkdtemp(" in code or "tempfile.TemporaryDirectory(" in code
    plots = re.findall(r"\.plot\(([^)]*)\)", code)
    assert plots and all(arg.strip() and not arg.strip().startswith(("'", '"')) for arg in plots), \
        f"a plot is saved to a literal path (the working directory): {plots}"


# --------------------------------------------------------------------------- the package


def test_importing_the_package_imports_no_numerics():
    probe = ("import sys, maglev_opt as mo\nnames = mo.__all__\n"
             "print(sorted({m.split('.')[0] for m in sys.modules} & {'numpy', 'scipy', 'casadi', 'cvxpy', 'matplotlib', 'pint'}))")
    done = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_loading_a_problem_imports_no_solver_or_figure():
    probe = (f"import sys, maglev_opt as mo\np = mo.load_problem({str(WORKSHEET)!r}, tune__starts=1)\n"
             "print(sorted({m.split('.')[0] for m in sys.modules} & {'casadi', 'cvxpy', 'clarabel', 'matplotlib', 'dask'}))")
    done = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_no_export_is_shadowed_by_a_submodule():
    """``maglev_opt.<name>`` is rebound to the submodule when a job first imports it: an export of that name would
    turn from a function into a module after the first call (why it is ``certify_design``, not ``certify``)."""
    submodules = {m.name for m in pkgutil.iter_modules(mo.__path__)}
    assert submodules & set(mo.__all__) == set()
    import maglev_opt.certify  # noqa: F401
    import maglev_opt.vehicle  # noqa: F401

    for name in mo.__all__:
        assert not inspect.ismodule(getattr(mo, name)), name
    assert callable(mo.certify_design) and callable(mo.vehicle_study)


# --------------------------------------------------------------------------- problems


def test_with_gives_a_new_problem_digest_and_toml(modal):
    p = modal
    q = p.with_(controller__structure="decentralized", tune__starts=1)
    assert q is not p and q.digest() != p.digest()
    assert q.section("controller").structure == "decentralized" and q.tune.starts == 1
    assert 'structure = "decentralized"' in q.to_toml() and "starts = 1" in q.to_toml()
    assert p.section("controller").structure == "modal" and p.digest() == load_problem(WORKSHEET).digest()  # unchanged
    assert q.source == p.source and q.name == p.name
    assert q.gives("tune.starts") and not p.gives("tune.starts")


def test_with_is_the_file_with_those_values(modal):
    """The same tree and digest as ``--set`` gives, for a quantity with its unit, a number and a boolean."""
    q = modal.with_({"spec.bandwidth": "12 Hz"}, plant__mass="3000 slug", tune__closed_form=True, constraints__max_sensitivity=1.8)
    r = load_problem(WORKSHEET, ['spec.bandwidth="12 Hz"', 'plant.mass="3000 slug"', "tune.closed_form=true",
                                 "constraints.max_sensitivity=1.8"])
    assert q.digest() == r.digest() and q.to_toml() == r.to_toml()
    assert math.isclose(q.spec.bandwidth, 2 * math.pi * 12.0) and q.tune.closed_form is True


def test_with_takes_numpy_scalars_and_none_restores_a_default(modal):
    q = modal.with_(constraints__max_sensitivity=np.float64(1.9), loop__delay=None)
    assert q.section("constraints").max_sensitivity == 1.9
    assert q.loop.delay == 0.0 and not q.gives("loop.delay") and modal.loop.delay > 0
    assert "delay" not in q.to_toml().split("[loop]")[1].split("[")[0]


@pytest.mark.parametrize("key, value", [("plant.mas", '"3000 slug"'), ("plant.mass", '"-1 kg"'), ("plant.mass", '"3 s"'),
                                        ("plant.mass", "3000"), ("controller.structure", '"hybrid"'), ("tune.starts", "1.5"),
                                        ("plnt.mass", '"3000 slug"')])
def test_with_fails_as_the_file_would(modal, key, value):
    """A bad key or value gives the one-line ProblemError of the file (here: of --set) with that value."""
    import tomllib

    with pytest.raises(ProblemError) as from_file:
        load_problem(WORKSHEET, [f"{key}={value}"])
    with pytest.raises(ProblemError) as from_api:
        modal.with_({key: tomllib.loads(f"v = {value}")["v"]})
    assert str(from_api.value) == str(from_file.value)
    assert "\n" not in str(from_api.value) and str(WORKSHEET) in str(from_api.value)


def test_with_rejects_what_no_file_can_hold(modal):
    with pytest.raises(ProblemError, match="plant.mass: .* is not a value a problem file can hold"):
        modal.with_(plant__mass=[1, 2])
    with pytest.raises(ProblemError, match="needs a dotted key such as plant.mass"):
        modal.with_(mass="3000 slug")
    with pytest.raises(ProblemError, match="mass is a value, not a table"):
        modal.with_(plant__mass__x=1)


def test_load_problem_with_keywords_or_a_mapping(decentralized):
    by_keyword = mo.load_problem(WORKSHEET, controller__structure="decentralized")
    by_mapping = mo.load_problem(WORKSHEET, DECENTRALIZED)
    by_name = mo.load_problem(WORKSHEET, overrides=DECENTRALIZED)
    by_set = load_problem(WORKSHEET, ['controller.structure="decentralized"'])
    assert by_keyword.digest() == by_mapping.digest() == by_name.digest() == by_set.digest() == decentralized.digest()
    with pytest.raises(TypeError, match="overrides are a mapping of dotted keys"):
        mo.load_problem(WORKSHEET, ['controller.structure="decentralized"'])
    with pytest.raises(ProblemError, match="plant.mas: unknown key; fix: did you mean plant.mass"):
        mo.load_problem(WORKSHEET, plant__mas="3000 slug")


# --------------------------------------------------------------------------- designs


def test_closed_form_is_the_analytic_design(decentralized, modal):
    from maglev_opt.jobs.analytic import analytic_study
    from maglev_opt.jobs.designs import resolve_design

    for p in (decentralized, modal):
        c = mo.closed_form(p)
        assert c.design == "analytic" and c.gains == resolve_design(p, "analytic").gains
    gains = analytic_study(decentralized).to_dict()["gains"]
    assert mo.closed_form(decentralized).gains_dict() == pytest.approx({k: gains[k] for k in ("Ka", "Kv", "Ki", "Kf")}, rel=1e-12)
    assert mo.closed_form(modal).names == ("heave", "sway", "pitch", "yaw")


def test_a_design_is_put_on_the_problems_channels(decentralized, modal):
    light = decentralized.with_(plant__mass="3000 slug")
    design = mo.resolve_design(light, mo.closed_form(decentralized))
    assert design.gains == mo.closed_form(decentralized).gains  # the gains carried over ...
    assert design.channels[0].plant.mass == pytest.approx(3000 * 14.593902937206364)  # ... on this problem's plant
    with pytest.raises(ValueError, match=r"channels \(module\) are not the problem's \(modal: heave, sway, pitch, yaw\)"):
        mo.resolve_design(modal, mo.closed_form(decentralized))
    with pytest.raises(ValueError, match="no gains"):
        mo.resolve_design(modal, mo.Controller("modal", mo.closed_form(modal).channels))
    with pytest.raises(TypeError, match="a design is a Controller"):
        mo.resolve_design(modal, 3)


def test_certify_design_takes_a_name_or_a_controller(decentralized):
    # A single-point box: no largest box to search, the certificate in a second.
    point = decentralized.with_(uncertainty__mass_min=1.0, uncertainty__mass_max=1.0, uncertainty__stiffness=0.0,
                                uncertainty__current_gain=0.0)
    by_name = mo.certify_design(point, "analytic")
    by_controller = mo.certify_design(point, mo.closed_form(point))
    assert by_name.certified == by_controller.certified
    assert by_name.to_dict()["decay_rate"] == by_controller.to_dict()["decay_rate"]
    assert by_name.status in ("certified", "not_certified")


# --------------------------------------------------------------------------- responses


def test_simulate_the_closed_form(decentralized):
    from maglev_opt.jobs.analytic import analytic_study

    r = mo.simulate(decentralized, "analytic", "gust")
    assert r.channel == "module" and r.design == "analytic" and not r.nonlinear
    assert r.t[0] == 0.0 and r.t[-1] == pytest.approx(decentralized.scenarios.gust.horizon)
    assert r["gap_error"] is r.gap_error and r.gap_error.shape == r.t.shape
    assert set(r.names) == {"Fd", "g", "gap_error", "coil_ampere_turns", "sc_ampere_turns", "acceleration", "sc_ramp_rate"}
    assert r.units["gap_error"] == "m" and r.units["Fd"] == "N"
    assert np.all(r.Fd == decentralized.scenarios.gust.force)
    # The exact peak, as the analytic job reports it.
    metrics = analytic_study(decentralized).to_dict()["scenarios"]["gust"]
    t, v = r.peak("gap_error")
    assert abs(v) == pytest.approx(metrics["peak_gap_error"], rel=1e-12) and t == pytest.approx(metrics["peak_gap_error_time"])
    assert abs(v) >= np.max(np.abs(r.gap_error))
    assert "gust" in repr(r) and "module channel" in repr(r)
    with pytest.raises(KeyError, match="'gap' is not a signal"):
        r["gap"]
    with pytest.raises(AttributeError):
        getattr(r, "gap")  # noqa: B009 (the attribute access is under test)


def test_simulate_a_modal_channel(modal):
    lead = mo.simulate(modal, "analytic", "step")
    assert lead.channel == "heave"
    pitch = mo.simulate(modal, "analytic", "step", channel="pitch")
    assert pitch.channel == "pitch" and pitch.gains == mo.closed_form(modal).gains[2]
    assert not np.allclose(pitch.coil_ampere_turns, lead.coil_ampere_turns)
    with pytest.raises(ValueError, match="'roll' is not a channel of this modal controller: use one of heave, sway, pitch, yaw"):
        mo.simulate(modal, "analytic", "step", channel="roll")
    with pytest.raises(ValueError, match="heave channel is a rigid-body mode"):
        mo.simulate(modal, "analytic", "gust", nonlinear=True)
    with pytest.raises(ValueError, match="'bump' is not a scenario"):
        mo.simulate(modal, "analytic", "bump")


def test_simulate_on_the_nonlinear_magnet(decentralized):
    small = decentralized.with_(scenarios__gust__horizon="0.2 s")
    r = mo.simulate(small, "analytic", "gust", nonlinear=True)
    assert r.nonlinear and r.result.passed
    assert set(r.names) == {"Fd", "g", "gap", "gap_error", "coil_ampere_turns"}
    assert r.gap_error == pytest.approx(r.gap - small.plant.nominal_gap)
    assert abs(r.peak("gap_error")[1]) == pytest.approx(r.result.peak_gap_error)
    # Small inputs: the nonlinear magnet follows the linear loop.
    linear = mo.simulate(small, "analytic", "gust")
    assert abs(r.peak("gap_error")[1]) == pytest.approx(abs(linear.peak("gap_error")[1]), rel=0.05)


def test_plot_returns_the_figure_and_saves_it(decentralized, tmp_path):
    r = mo.simulate(decentralized, "analytic", "descent", samples_per_second=200.0)
    fig = r.plot(tmp_path / "descent.png")
    assert (tmp_path / "descent.png").read_bytes()[:8] == PNG
    assert fig.axes and "descent" in fig.axes[0].get_title()
    assert r.plot(title="mine").get_suptitle() == "mine"


def test_to_dataframe_with_or_without_pandas(decentralized, monkeypatch):
    r = mo.simulate(decentralized, "analytic", "step", samples_per_second=200.0)
    try:
        import pandas  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="needs pandas, which maglev-opt does not depend on"):
            r.to_dataframe()
    else:
        frame = r.to_dataframe()
        assert list(frame.columns) == list(r.names) and frame.index.name == "t" and frame.attrs["units"]["t"] == "s"
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(ImportError, match="fix: pip install pandas"):
        r.to_dataframe()


# --------------------------------------------------------------------------- vehicle and run


def test_vehicle_study_hands_the_controller_to_the_job(decentralized, monkeypatch):
    """The wrapper resolves the design and passes it on with the options (the job itself is tested in tests/vehicle)."""
    import maglev_opt.jobs.vehicle as job

    calls = []
    monkeypatch.setattr(job, "vehicle_study", lambda problem, controller, **options: calls.append((problem, controller, options)))
    mo.vehicle_study(decentralized, "analytic", monte_carlo=False, nonlinear_scenarios=["gust"])
    (problem, controller, options), = calls
    assert problem is decentralized and controller.gains == mo.closed_form(decentralized).gains
    assert options == {"monte_carlo": False, "nonlinear_scenarios": ("gust",)}


@pytest.mark.slow
def test_vehicle_study_of_the_closed_form(decentralized):
    study = mo.vehicle_study(decentralized.with_(vehicle__horizon="2 s"), "analytic", monte_carlo=False, nonlinear_scenarios=())
    assert study.design == "analytic" and study.to_dict()["structure"] == "decentralized"


def test_run_writes_the_study_into_a_folder(decentralized, tmp_path, capsys):
    # The first stage: the wiring, not the study, is under test.
    result = mo.run(decentralized, tmp_path / "out", progress=False, settings=mo.RunSettings(stages=("analytic",)))
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert result.stages["analytic"].status == "ok" and summary["stages"]["analytic"]["status"] == "ok"
    assert set(summary["stages"]) == {"analytic"}
    assert summary["problem"]["digest"] == decentralized.digest()
    assert (tmp_path / "out" / "problem.toml").read_text() == decentralized.to_toml()
    assert capsys.readouterr().err == ""  # progress=False: silent


def test_run_settings_name_the_stages():
    with pytest.raises(ValueError, match="unknown stage"):
        mo.RunSettings(stages=("analytic", "flight"))
    assert mo.RunSettings(stages=("vehicle", "analytic")).stages == ("analytic", "vehicle")  # in the run's order
    with pytest.raises(TypeError):
        mo.RunSettings(("analytic",))  # keyword-only


def test_run_refuses_a_folder_another_writer_holds(decentralized, tmp_path):
    from maglev_opt.errors import UsageError
    from maglev_opt.interrupts import folder_lock

    with folder_lock(tmp_path), pytest.raises(UsageError, match="another writer holds this folder"):
        mo.run(decentralized, tmp_path, progress=False)
    assert not (tmp_path / "summary.json").exists()
