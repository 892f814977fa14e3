"""A frame car's mirror channels through the multistart: some channels with no feasible design, never a crash.

A new user's frame car (mirror-image frames, the modal controller) once crashed at exit 4 after 7 minutes: a warm
start taken from the feasibility phase, which has one variable more, entered an ordinary solve. Here the
Transrapid section with Ms held to 1.3: the roll channels' best Ms over the whole gain box is about 1.336 (an
independent min-max finds no better), every other channel has an optimum.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from maglev_opt.cli.main import main

ROOT = Path(__file__).resolve().parents[2]
TRANSRAPID = ROOT / "problems" / "transrapid.toml"


@pytest.mark.slow
def test_mirror_channels_without_a_feasible_design_exit_1_never_4(tmp_path):
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        code = main(["tune", str(TRANSRAPID), "--json", "--quiet", "--out", str(tmp_path),
                     "--set", "constraints.max_sensitivity=1.3", "--set", "tune.starts=8"])
    assert code == 1  # a design failure, with every channel's result kept
    r = json.loads(buffer.getvalue())
    statuses = {name: c["status"] for name, c in r["channels"].items()}
    rolls = [n for n in statuses if n.endswith("_roll")]
    assert len(rolls) == 4 and all(statuses[n] == "no_feasible_design_found" for n in rolls)
    assert all(s == "optimal" for n, s in statuses.items() if n not in rolls)
    for n in rolls:
        c = r["channels"][n]
        least = c["solver"]["least_violation"]
        # The least violation is the strict check's at the reported design: Ms just above 1.3, nothing else violated.
        assert least["binding_limits"] == ["Ms"]
        ms = next(x for x in c["constraints"] if x["name"] == "Ms")
        assert 1.3 < ms["value"] < 1.4 and [x["name"] for x in c["constraints"] if not x["satisfied"]] == ["Ms"]
        # Each mirror twin of an infeasible lead ran its own multistart and feasibility phase: no warm start from it.
        assert "warm_started_from" not in c
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "no_feasible_design_found"
