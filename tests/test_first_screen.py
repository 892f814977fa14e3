"""The answer on the first screen: the report's first 1,000 px in headless Chromium at 1,400 px width show the chosen
design's gains and its binding limits (read from the rendered page), and no sentence of a frame car's report is the
worksheet car's."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from html import unescape

import pytest

from maglev_opt.report.html import answer_text, render
from problems import ROOT

CHROMIUM = next((shutil.which(c) for c in ("chromium", "chromium-browser", "google-chrome") if shutil.which(c)), None)

#: Set after the page has laid out: every element tagged with a summary path whose box ends within the first screen.
VISIBLE = """<script>
window.addEventListener("load", () => {
  const seen = [];
  for (const el of document.querySelectorAll("[data-path]")) {
    const r = el.getBoundingClientRect();
    if (r.height > 0 && r.bottom + window.scrollY <= %d) seen.push(el.dataset.path + "\\t" + el.textContent);
  }
  for (const el of document.querySelectorAll("td")) {
    const r = el.getBoundingClientRect();
    if (r.height > 0 && r.bottom + window.scrollY <= %d) seen.push("td\\t" + el.textContent);
  }
  const out = document.createElement("pre");
  out.id = "first-screen";
  out.textContent = seen.join("\\n");
  document.body.appendChild(out);
});
</script>"""


def _summary(name: str) -> dict:
    return json.loads((ROOT / "results" / name / "summary.json").read_text())


def first_screen(html: str, tmp_path, height: int = 1000) -> list[tuple[str, str]]:
    """(data-path or "td", text) of every tagged number and table cell within the first ``height`` px at 1,400 px width."""
    page = tmp_path / "report.html"
    page.write_text(html.replace("</body>", VISIBLE % (height, height) + "</body>"), encoding="utf-8")
    proc = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1400,1000",
                           "--virtual-time-budget=5000", "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    found = re.search(r'<pre id="first-screen">(.*?)</pre>', proc.stdout, re.S)
    assert found, "the page's script did not run"
    return [tuple(unescape(line).split("\t", 1)) for line in found.group(1).splitlines() if "\t" in line]


@pytest.mark.skipif(CHROMIUM is None, reason="needs Chromium (Debian's chromium package; .ci/run installs it)")
def test_the_first_screen_shows_the_gains_and_the_binding_limits(tmp_path):
    summary = _summary("worksheet")
    html = render(summary, ROOT / "results" / "worksheet")
    seen = first_screen(html, tmp_path)
    paths = {p for p, _ in seen}
    chosen = summary["vehicle_choice"]["design"]
    for channel, gains in summary["vehicle"][chosen]["gains"].items():
        for k in gains:
            assert f"vehicle/{chosen}/gains/{channel}/{k}" in paths, f"{channel} {k} is not on the first screen"
    binding = [i for i, c in enumerate(summary["tune"]["constraints"]) if c["active"]]
    assert binding, "the worksheet's tuned design has binding limits"
    cells = {t for p, t in seen if p == "td"}
    for i in binding[:5]:
        assert f"tune/constraints/{i}/value" in paths and f"tune/constraints/{i}/bound" in paths
        assert summary["tune"]["constraints"][i]["name"] in cells
    # The gains read off the page are the summary's, in its display units (Kf in kA_turn/ft).
    kf = next(t for p, t in seen if p == f"vehicle/{chosen}/gains/heave/Kf")
    assert kf.endswith("kA_turn/ft") and float(kf.split()[0]) == pytest.approx(
        summary["vehicle"][chosen]["gains"]["heave"]["Kf"] / 1000 * 0.3048, rel=1e-4)


@pytest.mark.skipif(CHROMIUM is None, reason="needs Chromium (Debian's chromium package; .ci/run installs it)")
def test_the_frame_cars_first_screen_shows_its_gains(tmp_path):
    summary = _summary("transrapid")
    seen = first_screen(render(summary, ROOT / "results" / "transrapid"), tmp_path)
    chosen = summary["vehicle_choice"]["design"]
    paths = {p for p, _ in seen}
    assert all(f"vehicle/{chosen}/gains/{ch}/Ka" in paths for ch in summary["vehicle"][chosen]["gains"])
    assert any(p.startswith("tune/constraints/") for p in paths), "a binding limit is on the first screen"


#: Sentences true of the worksheet's car only: a report of another car must not carry them.
WORKSHEET_ONLY = ("12-module", "12 module", "12 identical", "1..12", "12 gap sensors", "12 canted", "roll damping",
                  "the worksheet's 12", "Slip", "fringing field and its eddy-current damping vehicle.roll_damping")


def _text(html: str) -> str:
    return unescape(re.sub(r"<[^>]+>", " ", re.sub(r"<(style|svg)\b.*?</\1>", " ", html, flags=re.S)))


def test_a_frame_cars_report_carries_no_worksheet_only_sentence():
    frame = _text(render(_summary("transrapid"), ROOT / "results" / "transrapid"))
    assert "the 32-magnet car on 4 levitation frames" in frame
    found = [p for p in WORKSHEET_ONLY if p.lower() in frame.lower()]
    assert not found, f"the Transrapid report says {found}"
    # The phrases are the worksheet car's own: its report has them (the check can fail).
    worksheet = _text(render(_summary("worksheet"), ROOT / "results" / "worksheet"))
    assert "the worksheet's 12-module car" in worksheet
    assert [p for p in WORKSHEET_ONLY if p.lower() in worksheet.lower()]


def test_the_terminal_summary_is_the_first_screen_in_text():
    summary = _summary("worksheet")
    text = answer_text(summary)
    chosen = summary["vehicle_choice"]["design"]
    assert text.splitlines()[0].startswith("Status: ")
    assert f"Gains ({len(summary['vehicle'][chosen]['gains'])} channels):" in text
    assert "Binding limits" in text and "<" not in text.replace("<=", "")
    for c in summary["tune"]["constraints"][:3]:
        if c["active"]:
            assert c["name"] in text
    assert " in / " in text  # limits in the problem's display units (inches), not SI
