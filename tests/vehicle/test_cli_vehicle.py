"""``maglev-opt vehicle`` end to end: JSON in SI with a units map, figures, exit codes."""

import json

import pytest

from maglev_opt.cli.main import main
from problems import ROOT

VEHICLE = str(ROOT / "problems" / "vehicle.toml")
FAST = ['scenarios.descent.duration="1 s"', 'scenarios.descent.horizon="1 s"', "ride.monte_carlo_runs=20",
        'ride.monte_carlo_duration="1 s"']


def sets(items):
    out = []
    for item in items:
        out += ["--set", item]
    return out


@pytest.mark.slow
def test_json_and_figures(tmp_path, capsys):
    assert main(["vehicle", VEHICLE, "--json", "--out", str(tmp_path), *sets(FAST)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["units"]["motions"]["z"] == "m"
    assert result["certificate"]["certified"] is True
    assert set(result["nonlinear"]) == {"gust", "descent", "step", "combined"}
    assert json.loads((tmp_path / "summary.json").read_text())["form"] == "coupled rigid body"
    for stem in ("vehicle_gust", "vehicle_descent", "module_gaps_gust", "sway_yaw_recovery"):
        assert (tmp_path / f"{stem}.png").exists() and (tmp_path / f"{stem}.svg").exists()


def test_bad_vehicle_keys_exit_2(capsys):
    assert main(["vehicle", VEHICLE, "--set", 'vehicle.cant_angle="-5 deg"']) == 2
    err = capsys.readouterr().err
    assert "vehicle.cant_angle" in err and "fix:" in err
    assert main(["vehicle", VEHICLE, "--set", 'ride.speed="3 kg"']) == 2


def test_unstable_vehicle_exits_1_with_everything_printed(capsys):
    """The worksheet problem with the worksheet's inertia (slip 6 kept) and the module loop's closed form on every module (the
    decentralized controller): unstable in pitch, exit 1, JSON still out."""
    worksheet = str(ROOT / "problems" / "worksheet.toml")
    inertia = ["--set", 'vehicle.pitch_inertia="882500 slug*ft**2"', "--set", 'vehicle.yaw_inertia="882500 slug*ft**2"',
               "--set", 'controller.structure="decentralized"']
    assert main(["vehicle", worksheet, "--json", *inertia, "--set", "ride.monte_carlo_runs=20", "--set", 'ride.monte_carlo_duration="1 s"']) == 1
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert result["status"] == "failed" and result["stability"]["stable"] is False
    assert result["stability"]["dominant_motion"] == "theta"
    assert set(result["nonlinear"]) == {"gust", "descent", "step", "combined"} and result["ride"]["module"]["exact"]
    assert result["units"]["spectral_abscissa"] == "1/s"  # results.RATE: one unit for every real part
    assert captured.err.count("\n") == 1 and "unstable" in captured.err
    # The offending mode by name, with its mass factor and frequency (the exact modal loop's pole).
    assert "the pitch mode, mass factor 0.278 is unstable at 249.7 Hz" in captured.err
    assert result["stability"]["unstable_modes"] == ["pitch"]
