"""Shared problem factories and the worksheet's reference numbers (worksheet.md sections 1-3)."""

from __future__ import annotations

from pathlib import Path

from maglev_opt.problem import load_problem

ROOT = Path(__file__).resolve().parent.parent
WORKSHEET = ROOT / "problems" / "worksheet.toml"

FT = 0.3048
INCH = 0.0254
LBF = 4.4482216152605
SLUG = 14.593902937206364
KA_TURN = 1000.0

# Section 2.5 in SI.
MASS = 4192.5 * SLUG
KZ = 3372000 * LBF / FT
KIC = 17984 * LBF / KA_TURN
# The worksheet's rounded gains in its own units (Kf in kA-turn/ft) and in SI.
ROUNDED = {"Ka": 0.00015866, "Kv": 0.0252, "Ki": 28.3599, "Kf": 2463.2}
ROUNDED_SI = [ROUNDED["Ka"], ROUNDED["Kv"], ROUNDED["Ki"], ROUNDED["Kf"] * KA_TURN / FT]


def worksheet(*overrides: str):
    """The worksheet problem in its default (physics) mode, with optional --set overrides."""
    return load_problem(WORKSHEET, list(overrides))


def worksheet_faithful(*overrides: str):
    return load_problem(WORKSHEET, ['model.mode="worksheet"', *overrides])

IDEAL_LOOP = ('loop.coil_time_constant="0 s"', 'loop.delay="0 s"', 'loop.sensor_bandwidth="0 Hz"')


def worksheet_ideal(*overrides: str):
    """The worksheet in physics mode with the ideal loop of sections 1-3 (no coil lag, sensor filter or delay)."""
    return load_problem(WORKSHEET, [*IDEAL_LOOP, *overrides])


def module_design(problem, gains=None, design: str = "analytic"):
    """The decentralized controller (every module its own loop) with ``gains`` [Ka, Kv, Ki, Kf] (SI), default the
    module loop's closed form: the design tests of the module loop and of the car's marginal modes mean."""
    from maglev_opt.jobs.tune import channel_closed_forms
    from maglev_opt.vehicle import channel_set

    module = channel_set(problem, structure="decentralized")
    return module.with_gains([channel_closed_forms(problem, module)["module"].vector if gains is None else gains], design)


def module_study(problem, gains=None, **options):
    """:func:`~maglev_opt.jobs.vehicle.vehicle_study` of :func:`module_design` (the decentralized controller)."""
    from maglev_opt.jobs.vehicle import vehicle_study

    return vehicle_study(problem, module_design(problem, gains), **options)


def committed_run(name: str) -> tuple[dict, str]:
    """(summary.json, report.html) of the committed results/<name> (`make results`), or the test is skipped without them."""
    import json

    import pytest

    out = ROOT / "results" / name
    path = out / "summary.json"
    if not path.exists():
        pytest.skip(f"no {path.relative_to(ROOT)}: run `make results` and commit results/")
    return json.loads(path.read_text()), (out / "report.html").read_text()


def committed_car(summary: dict, problem_path):
    """(the judged design's committed vehicle entry, the car the code builds from its committed gains, the loop model):
    the committed gains per channel, rebuilt into the coupled car by jobs.vehicle.certified_car."""
    from maglev_opt.jobs.vehicle import certified_car
    from maglev_opt.model.loop_model import loop_model
    from maglev_opt.vehicle import GAIN_NAMES, channel_set

    design = summary["vehicle_choice"]["design"]
    v = summary["vehicle"][design]
    problem = load_problem(problem_path)
    controller = channel_set(problem)
    controller = controller.with_gains([[v["gains"][c.name][g] for g in GAIN_NAMES] for c in controller.channels], design)
    model = loop_model(problem)
    return v, certified_car(problem, model, controller).vehicle, model


def assert_committed_poles(v: dict, car) -> None:
    """The car's eigenvalues are the committed ones: its spectral abscissa to 1e-9, every pole to 1e-7."""
    import numpy as np
    import pytest

    assert car.spectral_abscissa == pytest.approx(v["stability"]["spectral_abscissa"], rel=1e-9)
    poles = np.array([complex(p["re"], p["im"]) for p in v["poles"]], dtype=complex)
    assert np.allclose(np.sort_complex(np.linalg.eigvals(car.A)), np.sort_complex(poles), rtol=1e-7, atol=1e-9 * np.abs(poles).max())



def assert_committed_sampled_limits(out: Path, summary: dict) -> None:
    """Every channel's exported gains (``summary["export"]``) on its own sampled loop at every model of its set, recomputed
    from the committed problem file in ``out``: the committed limit rows, their verdicts and values (rel 1e-9)."""
    import math

    from maglev_opt.design.digital_controller import digital_loop
    from maglev_opt.vehicle import channel_set

    problem = load_problem(out / "problem.toml")
    ex = summary["export"]
    for ch, gains in zip(channel_set(problem).channels, ex["gains"]):
        rows = digital_loop(problem, gains, ex["sample_rate_hz"], channel=ch).limits
        stored = ex["channels"][ch.name]["limits"]
        assert [r["name"] for r in rows] == [r["name"] for r in stored]
        for fresh, ref in zip(rows, stored):
            assert fresh["satisfied"] == ref["satisfied"]
            assert math.isclose(fresh["value"], ref["value"], rel_tol=1e-9, abs_tol=1e-15), (ch.name, fresh["name"])
