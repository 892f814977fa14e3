"""bench() returns figures silently; the certify sources stay free of placeholder markers."""

import math
from pathlib import Path

import maglev_opt.certify as certify
from maglev_opt.certify.bench import bench


def test_bench_returns_figures_and_prints_nothing(capsys):
    out = bench(repeats=1)
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""
    for key in ("n3_certificate_s", "n3_exact_check_s", "n44_certificate_s", "n44_exact_check_s"):
        assert math.isfinite(out[key]) and out[key] > 0
    assert out["n44_states"] == 44 and out["certified"] is True
    for key in ("worksheet_nominal_certificate_s", "worksheet_exact_check_s", "worksheet_robust_certificate_s",
                "worksheet_largest_box_s"):
        assert math.isfinite(out[key]) and out[key] > 0
    assert out["worksheet_vertices"] == 4 and out["worksheet_robust_certified"] is True


def test_no_placeholder_markers_and_public_names():
    markers = ["TO" + "DO", "FIX" + "ME", "NotImplemented" + "Error"]
    root = Path(certify.__file__).parent
    for path in root.glob("*.py"):
        text = path.read_text()
        assert text.splitlines()[0].startswith('"""'), path
        for m in markers:
            assert m not in text, (path, m)
    for name in certify.__all__:
        obj = getattr(certify, name)
        assert getattr(obj, "__doc__", None), name
