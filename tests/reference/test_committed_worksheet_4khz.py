"""The committed digital controller (results/worksheet_4khz, `make results`): its numbers checked independently.

The run behind it takes about 11 minutes (the export stage: tuning against the sampled loop, the sample-rate
sweep, the host and Cortex-M4 proofs), too long to repeat in the suite; these tests check what it wrote instead:
the discrete eigenvalues against the committed closed-loop matrices, every limit against its bound, the sampled
limits recomputed from the committed gains, and the report's export section against summary.json.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from problems import ROOT, assert_committed_sampled_limits

OUT = ROOT / "results" / "worksheet_4khz"


@pytest.fixture(scope="module")
def committed():
    path = OUT / "summary.json"
    if not path.exists():
        pytest.skip(f"no {path.relative_to(ROOT)}: run `make results` and commit results/")
    summary = json.loads(path.read_text())
    controller = json.loads((OUT / "export" / "controller.json").read_text())
    return summary, controller


def _within(row) -> bool:
    return row["value"] <= row["bound"] if row["sense"] == "upper" else row["value"] >= row["bound"]


def test_the_run_is_verified_and_the_c_is_the_design_that_meets_every_limit(committed):
    summary, controller = committed
    assert summary["status"] == "verified" and summary["exit_code"] == 0
    ex = summary["export"]
    assert ex["sample_rate_hz"] == 4000.0 and ex["status"] == "ok" and ex["structure"] == "modal"
    # the discretized continuous design misses a limit at 4 kHz; the design tuned against the sampled loop meets all
    assert not all(r["satisfied"] for r in ex["designs"]["discretized"]["limits"])
    assert ex["exported"] == "tuned_for_sampling" and ex["designs"]["tuned_for_sampling"]["verified"]
    assert ex["gains"] == ex["designs"]["tuned_for_sampling"]["gains"]
    # every limit decided here from value, bound and sense alone (spectral radius: strictly inside the unit circle)
    for row in ex["limits"]:
        ok = row["value"] < row["bound"] if row["name"].endswith("spectral_radius") else _within(row)
        assert ok and row["satisfied"], row
    assert ex["host"]["status"] == "passed" and ex["host"]["max_relative_error"] <= ex["host"]["tolerance"]
    assert controller["exported"] == "tuned_for_sampling" and controller["gains"] == ex["gains"]


def test_discrete_eigenvalues_are_those_of_the_committed_closed_loop_matrices(committed):
    summary, controller = committed
    for name, ch in summary["export"]["channels"].items():
        A = np.array(controller["channel_loops"][name]["closed_loop"]["A"])
        eig = np.linalg.eigvals(A)
        stored = np.array(sorted(e["abs"] for e in ch["eigenvalues"]))
        # The fast modes sampled at 4 kHz cluster near z = 0 (|z| ~ 4e-4), a nearly defective block whose eigenvalues
        # move as eps^(1/k) with the LAPACK build (measured 2.2e-4 between two machines); the rest agree to 1e-9.
        cluster = stored < 1e-2
        found = np.sort(np.abs(eig))
        assert np.allclose(found[~cluster], stored[~cluster], rtol=1e-9, atol=1e-12), name
        assert np.array_equal(found < 1e-2, cluster) and np.allclose(found[cluster], stored[cluster], rtol=0, atol=1e-3), name
        assert ch["spectral_radius"] == pytest.approx(np.max(np.abs(eig)), rel=1e-12) and ch["spectral_radius"] < 1


@pytest.mark.slow
def test_sampled_limits_recomputed_from_the_committed_gains(committed):
    """The exported gains of every channel on its sampled loop, every model of the set: the committed limits."""
    summary, _ = committed
    assert_committed_sampled_limits(OUT, summary)


def test_report_export_section_prints_the_summary_numbers(committed):
    from test_run_report import ReportParser, _si_of_text, lookup

    summary, _ = committed
    html = (OUT / "report.html").read_text(encoding="utf-8")
    section = html.split('<section id="export">', 1)[1].split("</section>", 1)[0]
    parser = ReportParser()
    parser.feed(section)
    numbers = [t for t in parser.tagged if "data-unit" in t and t["data-path"].startswith("export/")]
    assert len(numbers) > 40
    for t in numbers:
        stored, shown = lookup(summary, t["data-path"]), _si_of_text(t)
        assert math.isclose(shown, stored, rel_tol=10 ** (1 - int(t["data-digits"])), abs_tol=1e-300), (t["data-path"], t["text"], stored)
    assert "Tuned against the sampled loop" in section and 'data-figure="anti_windup_step"' in section
    assert 'data-path="export/discrete/phase_margin"' in section and 'data-path="export/continuous/phase_margin"' in section
