"""Every number report.html shows is at its path in summary.json, in the SI unit the one map (report/field_units.py) gives.

The report of each committed result (results/*/summary.json, figures beside it) is rendered afresh and every number
element (``<span class="num" data-path data-unit data-si>``, and ``<span class="na" data-path>`` where it shows n/a)
is walked. The check fails on a path missing from summary.json unless it is under a part declared optional
(``OPTIONAL``), on a number with no unit in the map, on a number tagged with another unit than the map's, and on one
field shown in two SI units. Mutated copies of a summary show that the check can fail.
"""

from __future__ import annotations

import copy
import json
import math
from collections import defaultdict
from html.parser import HTMLParser

import pytest

from maglev_opt.report.field_units import FIELDS, SummaryUnits, value_at
from maglev_opt.report.html import render
from maglev_opt.units import Q_
from problems import ROOT

#: Every committed result with a report (the worksheet, the worksheet at 4 kHz with its export stage, the sweep, ...).
RESULTS = sorted(p.parent.name for p in (ROOT / "results").glob("*/summary.json") if (p.parent / "report.html").exists())
_MISSING = object()


class NumberSpans(HTMLParser):
    """The attributes and text of every number element of a page (and of every n/a, number or text)."""

    def __init__(self):
        super().__init__()
        self.spans: list[dict] = []
        self._open: dict | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "span" and a.get("class") in ("num", "na") and "data-path" in a:
            self._open = dict(a, text="")

    def handle_data(self, data):
        if self._open is not None:
            self._open["text"] += data

    def handle_endtag(self, tag):
        if tag == "span" and self._open is not None:
            self.spans.append(self._open)
            self._open = None


def number_spans(html: str) -> list[dict]:
    parser = NumberSpans()
    parser.feed(html)
    parser.close()
    return parser.spans


def _tag(unit: str) -> str:
    return "" if unit == "1" else unit  # how the page tags a pure number


def unit_problems(summary: dict, spans: list[dict]) -> list[str]:
    """Every way a page's numbers (its :func:`number_spans`) disagree with summary.json and the units map, one line each."""
    units = SummaryUnits(summary)
    problems, shown_in = [], defaultdict(set)
    for span in spans:
        path = span["data-path"]
        if span["class"] == "na" and value_at(summary, path, _MISSING) is _MISSING:
            if units.optional(path) is None:
                problems.append(f"{path}: not in summary.json (shown n/a), and no part above it is declared optional")
            continue
        if "data-si" not in span:  # a string or flag shown n/a: it has no unit
            continue
        expected = units.unit(path)
        if expected is None:
            problems.append(f"{path}: no SI unit in the map (report/field_units.py FIELDS, or the declaration it points at)")
        elif span["data-si"] != _tag(expected):
            problems.append(f"{path}: tagged {span['data-si']!r}, the map says {expected!r}")
        shown_in[units.field(path)].add(span["data-si"])
    problems += [f"{f}: shown in {len(si)} SI units {sorted(si)}" for f, si in shown_in.items() if len(si) > 1]
    return problems


@pytest.fixture(scope="module")
def rendered():
    """result name -> (summary, the number elements of its report rendered now)."""
    out = {}
    for name in RESULTS:
        directory = ROOT / "results" / name
        summary = json.loads((directory / "summary.json").read_text())
        out[name] = (summary, number_spans(render(summary, directory)))
    return out


def test_the_committed_results_with_reports_are_checked():
    assert {"worksheet", "worksheet_4khz", "sweep", "closed_form"} <= set(RESULTS), RESULTS


@pytest.mark.parametrize("name", RESULTS)
def test_every_number_has_its_path_and_one_unit_from_the_map(rendered, name):
    summary, spans = rendered[name]
    assert sum(s["class"] == "num" for s in spans) > 250, "the walk found too few numbers: is the page tagged?"
    problems = unit_problems(summary, spans)
    assert not problems, f"{len(problems)} numbers of results/{name}'s report:\n" + "\n".join(problems[:40])


def _stored_from_shown(span: dict) -> float:
    """The number as printed, converted back from the unit it is printed in to the SI unit it is tagged with."""
    number = float(span["text"].split()[0])
    unit, si = span["data-unit"], span["data-si"]
    if unit == si:
        return number
    if unit == "Hz" and si == "rad/s":  # pint takes the radian as 1: Hz -> rad/s would not multiply by 2 pi
        return number * 2 * math.pi
    return Q_(number, unit or "dimensionless").to(si or "dimensionless").magnitude


@pytest.mark.parametrize("name", RESULTS)
def test_every_number_shown_is_the_stored_value_in_its_unit(rendered, name):
    """The tag is the unit the number was converted from: printed and converted back, it is the stored value."""
    summary, spans = rendered[name]
    wrong = []
    for span in (s for s in spans if s["class"] == "num"):
        stored = value_at(summary, span["data-path"])
        # The page prints data-digits significant digits: at most half a unit of the last one off.
        if not math.isclose(_stored_from_shown(span), stored, rel_tol=10 ** (1 - int(span["data-digits"])), abs_tol=1e-300):
            wrong.append(f"{span['data-path']}: shows {span['text']!r} [{span['data-si']}], stored {stored!r}")
    assert not wrong, "\n".join(wrong[:40])


def test_a_missing_part_declared_optional_is_excused(rendered):
    """results/vehicle skips the tune stage: its tuned columns are n/a and that is right, by OPTIONAL."""
    if "vehicle" not in rendered:
        pytest.skip("no results/vehicle report")
    summary, spans = rendered["vehicle"]
    units = SummaryUnits(summary)
    excused = [s["data-path"] for s in spans
               if s["class"] == "na" and value_at(summary, s["data-path"], _MISSING) is _MISSING]
    assert "tune/gains/Kf" in excused and all(units.optional(p) for p in excused)


def test_a_renamed_key_fails_the_check(rendered):
    summary, _ = rendered["worksheet"]
    renamed = copy.deepcopy(summary)
    stability = renamed["vehicle"]["tuned"]["stability"]
    stability["spectral_abscissa_renamed"] = stability.pop("spectral_abscissa")
    problems = unit_problems(renamed, number_spans(render(renamed, ROOT / "results" / "worksheet")))
    # Three places show it: the first screen's vehicle line and two tables.
    assert problems == ["vehicle/tuned/stability/spectral_abscissa: not in summary.json (shown n/a), "
                        "and no part above it is declared optional"] * 3, problems


def test_a_unit_no_result_declares_fails_the_check(rendered):
    summary, _ = rendered["worksheet"]
    undeclared = copy.deepcopy(summary)
    del undeclared["vehicle"]["tuned"]["units"]["spectral_abscissa"]
    problems = unit_problems(undeclared, number_spans(render(undeclared, ROOT / "results" / "worksheet")))
    assert problems and all(p.startswith("vehicle/tuned/stability/spectral_abscissa: no SI unit in the map") for p in problems), problems


def test_a_field_shown_in_two_units_fails_the_check(rendered):
    """The review's case, by hand: one field tagged 1/s in one table and rad/s in another."""
    summary, _ = rendered["worksheet"]
    path = "vehicle/tuned/stability/spectral_abscissa"
    html = "".join(f'<span class="num" data-path="{path}" data-unit="{si}" data-si="{si}" data-digits="6">-0.93 {si}</span>'
                   for si in ("1/s", "rad/s"))
    assert unit_problems(summary, number_spans(html)) == [f"{path}: tagged 'rad/s', the map says '1/s'", f"{path}: shown in 2 SI units ['1/s', 'rad/s']"]


def test_no_row_of_the_map_is_hidden_behind_an_earlier_one():
    """The first matching row wins: a row whose every path an earlier row already matches would never be used."""
    hidden = []
    for i, row in enumerate(FIELDS):
        mine = row.pattern.split("/")
        for earlier in FIELDS[:i]:
            theirs = earlier.pattern.split("/")
            if len(theirs) == len(mine) and all(t in ("*", m) for t, m in zip(theirs, mine)):
                hidden.append(f"{row.pattern} (behind {earlier.pattern})")
    assert not hidden, hidden


@pytest.mark.parametrize("name", RESULTS)
def test_a_stable_car_lists_no_unstable_mode_anywhere(name):
    """Every committed vehicle result: unstable_modes is empty wherever stable is true (issue #31)."""
    path = ROOT / "results" / name / "summary.json"
    if not path.exists():
        pytest.skip(f"no {path}")
    for design, v in json.loads(path.read_text()).get("vehicle", {}).items():
        stability = v.get("stability") if isinstance(v, dict) else None
        if isinstance(stability, dict) and stability.get("stable"):
            assert stability.get("unstable_modes", []) == [], design
