"""report.html: one self-contained page (SVG figures inline) of a run's typed result, rendered from its summary.json form.

Every number on the page is looked up in that dict by its path and printed in
the problem's display units; its SI unit is the one :mod:`.field_units` finds
declared for that path, never one stated where it is printed. Its element
carries the path, the unit it is printed in and the SI unit of the stored value
(``data-path``, ``data-unit``, ``data-si``), so a reader, or a test, can check
each one against summary.json. A value shown n/a carries its path too: a check
tells a renamed key (missing) from a value that does not exist (null).
"""

from __future__ import annotations

import math
import re
from html import escape
from pathlib import Path
from types import SimpleNamespace

from ..display import Display, display_kind
from ..jobs.run_result import RunResult
from ..results import finite
from .field_units import SummaryUnits, value_at

#: Sections of the page in order: (id, heading). Tests check that each is present.
SECTIONS = (
    ("answer", "The answer"),
    ("summary", "Stages"),
    ("problem", "Problem"),
    ("slips", "Worksheet slips and corrections"),
    ("gains", "Gains: closed form against tuned"),
    ("constraints", "Constraints"),
    ("robustness", "Robustness"),
    ("certificate", "Certificates"),
    ("responses", "Responses"),
    ("vehicle", "Vehicle"),
    ("sweep", "Sweep"),
    ("export", "Digital controller and its C code"),
    ("files", "Output files"),
)

STYLE = """
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em}h2{border-bottom:2px solid #ddd;padding-bottom:.2em;margin-top:2em}h3{margin-bottom:.3em}
table{border-collapse:collapse;margin:.6em 0 1em;font-size:.92em}th,td{border:1px solid #ccc;padding:.25em .6em;text-align:left;vertical-align:top}
th{background:#f3f3f3}td.n,span.num{font-variant-numeric:tabular-nums;white-space:nowrap}
.ok{color:#176b2c;font-weight:600}.failed,.error{color:#b00020;font-weight:600}.skipped{color:#777}
.banner{padding:.6em 1em;border-radius:6px;margin:1em 0;font-weight:600}
.answer{display:grid;grid-template-columns:minmax(0,1fr) minmax(0,1fr);gap:0 1.5em}.answer table{font-size:.85em;margin:.2em 0 .6em}
.answer h3{font-size:1em;margin:.4em 0 .1em}.answer ul{margin:.2em 0;padding-left:1.2em;font-size:.9em}
nav{font-size:.85em}.banner.ok{background:#e6f4ea}.banner.failed{background:#fdecea}
tr.violated td{background:#fdecea}tr.active td{background:#fff8e1}
figure{margin:1em 0 2em}figure svg{max-width:100%;height:auto;display:block}figcaption{font-size:.9em;color:#444;margin-top:.3em}
code{background:#f5f5f5;padding:0 .2em}.na{color:#999}
"""

_DEG = 180.0 / math.pi
#: How a number in each SI unit is shown unless its call site prefers otherwise: in the problem's display units
#: where it names one, angles in degrees, speeds in km/h, a ratio of like units as a plain number; any other
#: unit as itself ("si").
DEFAULT_SHOW = {"m": "length", "N": "force", "A": "ampere_turns", "kg": "mass", "N/m": "stiffness", "N/A": "current_gain",
                "A/m": "kf", "A/s": "ampere_turns/s", "rad": "deg", "m/s": "km/h", "m/m": "ratio"}
#: Every way of showing a number but "si", and the SI unit it shows: a call site may prefer one of these for its
#: number's unit (a delay in ms, a frequency in Hz), never name the unit itself.
SHOWS = {show: si for si, show in DEFAULT_SHOW.items()} | {"ms": "s", "Hz": "rad/s"}


class Numbers:
    """Looks numbers up in the summary by path and formats them in display units, tagged for checking.

    Each number's SI unit comes from :class:`~maglev_opt.report.field_units.SummaryUnits` (what the results declare);
    a call site says at most its significant digits and a way of showing it (``show``, one of :data:`SHOWS`, or "si").
    """

    def __init__(self, summary: dict):
        self.summary = summary
        self.si_units = SummaryUnits(summary)
        self.display_units = SimpleNamespace(**summary["problem"]["display"])
        self.show = Display(self.display_units)

    def get(self, path: str):
        return value_at(self.summary, path)

    def _format(self, v: float, si: str, show: str, digits: int | None) -> tuple[str, str, str, int]:
        """(number, unit label, pint unit of the number, significant digits) of ``v`` [``si``] shown as ``show``."""
        u = self.display_units
        via_display = {"length": (u.length, self.show.length, 6), "force": (u.force, self.show.force, 6),
                       "ampere_turns": (u.ampere_turns, self.show.ampere_turns, 6), "mass": (u.mass, self.show.mass, 6),
                       "stiffness": (f"{u.force}/{u.gain_length}", self.show.stiffness, 7),
                       "current_gain": (f"{u.force}/{u.ampere_turns}", self.show.current_gain, 7),
                       "kf": (f"{u.ampere_turns}/{u.gain_length}", self.show.kf, 6),
                       # Ampere-turns per second scale as ampere-turns do.
                       "ampere_turns/s": (f"{u.ampere_turns}/s", self.show.ampere_turns, 6)}
        if show in via_display:
            unit, fmt, n = via_display[show]
            return fmt(v).split(" ", 1)[0], unit, unit, n
        n = digits or 4
        scaled = {"deg": ("deg", "deg", v * _DEG), "ms": ("ms", "ms", v * 1e3), "Hz": ("Hz", "Hz", v / (2 * math.pi)),
                  "km/h": ("km/h", "km/hour", v * 3.6), "ratio": ("", "", v)}
        if show in scaled:
            label, unit, x = scaled[show]
            return f"{x:.{n}g}", label, unit, n
        unit = "" if si == "1" else si
        return f"{v:.{n}g}", unit, unit, n

    def __call__(self, path: str, digits: int | None = None, *, show: str | None = None) -> str:
        """The number at ``path`` in its unit of :class:`SummaryUnits`, shown as ``show`` (default: :data:`DEFAULT_SHOW`).

        Raises
        ------
        ValueError
            For a ``show`` that cannot show the number's SI unit (ms for a length).
        """
        si = self.si_units.unit(path)
        # The stored value's SI unit as the page tags it: "" for a pure number, "?" where nothing declares one.
        si_tag = "?" if si is None else ("" if si == "1" else si)
        v = self.get(path)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            # Tagged with its path, so that a check tells a missing key (a renamed one) from a value that does not exist.
            return f'<span class="na" data-path="{escape(path)}" data-si="{escape(si_tag)}">{"n/a" if v is None else escape(str(v))}</span>'
        if si is None:
            number, label, unit, n = f"{v:.{digits or 4}g}", "", "", digits or 4
        else:
            show = show or DEFAULT_SHOW.get(si, "si")
            if show != "si" and SHOWS.get(show) != si:
                raise ValueError(f"{path} is in {si}: it cannot be shown as {show!r}")
            number, label, unit, n = self._format(float(v), si, show, digits)
        text = f"{number} {label}".strip()
        return (f'<span class="num" data-path="{escape(path)}" data-unit="{escape(unit)}" data-si="{escape(si_tag)}" '
                f'data-digits="{n}">{escape(text)}</span>')

    def limit(self, path: str) -> str:
        """A Limit's value, bound or NLP value (or a sweep axis's end), shown as every Limit is: :func:`display_kind` of its unit."""
        si = self.si_units.unit(path)
        show, digits = display_kind(si) if si is not None else ("si", None)
        return self(path, digits, show=show if show in SHOWS else "si")

    def text(self, path: str, css: bool = False) -> str:
        """A string or flag from the summary, tagged with its path (``css``: coloured by status)."""
        v = self.get(path)
        if v is None:
            return f'<span class="na" data-path="{escape(path)}">n/a</span>'
        shown = ("yes" if v else "no") if isinstance(v, bool) else str(v)
        cls = f' class="{_status_class(shown)}"' if css else ""
        return f'<span data-path="{escape(path)}" data-text="1"{cls}>{escape(shown)}</span>'


#: How many binding limits the first screen lists (the rest: the Constraints section).
ANSWER_LIMITS = 10


def _range_end(point: dict) -> str:
    """One end of an assumption's range as the entry gives it: its value ("0 m"), or the factor on the value ("x0.5")."""
    return escape(str(point["value"])) if point.get("value") not in (None, "") else f"x{point['factor']:g}"


def _metric_name(metric: str | None) -> str:
    return {"decay_rate": "car's decay rate", "worst_limit_margin": "worst limit's margin",
            "vehicle_worst_limit_margin": "worst margin of the car's limits at every magnet"}.get(metric or "", f"margin of {metric}")


def _status_class(status: str) -> str:
    if status in ("ok", "optimal", "certified", "closed_form", "verified", "evaluated", "passed", "complete", "yes"):
        return "ok"
    if status in ("skipped", "n/a"):
        return "skipped"
    return "failed"


def _table(headers: list[str], rows: list[list[str]], row_classes: list[str] | None = None) -> str:
    head = "".join(f"<th>{escape(h)}</th>" for h in headers)
    body = []
    for i, row in enumerate(rows):
        cls = f' class="{row_classes[i]}"' if row_classes and row_classes[i] else ""
        body.append(f"<tr{cls}>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _pairs(rows: list[tuple[str, str]]) -> str:
    return "<table><tbody>" + "".join(f"<tr><th>{escape(k)}</th><td>{v}</td></tr>" for k, v in rows) + "</tbody></table>"


def _svg(path: Path) -> str:
    """An SVG file's markup for inlining: without its XML declaration and DOCTYPE (invalid inside HTML)."""
    text = path.read_text(encoding="utf-8")
    text = re.sub(r"<\?xml[^>]*\?>", "", text)
    text = re.sub(r"<!DOCTYPE[^>]*>", "", text, flags=re.S)
    return text.strip()


class _Page:
    def __init__(self, summary: dict, out_dir: Path):
        self.s = summary
        self.out = out_dir
        self.n = Numbers(summary)

    def figures(self, stage: str) -> str:
        parts = []
        for f in self.s.get("figures", []):
            if f["stage"] != stage or "svg" not in f or not (self.out / f["svg"]).exists():
                continue
            parts.append(f'<figure id="fig-{escape(f["name"])}" data-figure="{escape(f["name"])}">{_svg(self.out / f["svg"])}'
                         f'<figcaption>{escape(f["caption"])}</figcaption></figure>')
        return "".join(parts)

    def _when(self, base: str, limit: dict) -> str:
        """When a time limit's value is reached: its peak's time, and on a plateau the time it is first reached."""
        if limit.get("time") is None:
            return ""
        at = self.n(f"{base}/time", 4, show="si")
        if limit.get("plateau_from") is None:
            return at
        return f"{self.n(f'{base}/plateau_from', 3, show='si')} on (flat within 0.1 % to its peak at {at})"

    def _car(self, capital: bool = False) -> str:
        """The problem's car in words ("the worksheet's 12-module car", "the 32-magnet car on 4 levitation frames")."""
        text = str(self.n.get("problem/car/description") or "the car")
        return escape(text[0].upper() + text[1:] if capital else text)

    def _magnet(self) -> str:
        return escape(str(self.n.get("problem/car/magnet_word") or "magnet"))

    def _coil(self) -> str:
        """What the car's coil_i outputs are: the hybrid magnet's control coil, or a normal-conducting magnet's whole
        current's swing from its operating point."""
        return "current swing" if self.n.get("problem/magnet/kind") == "normal_conducting" else "control coil"

    def stage_note(self, stage: str) -> str:
        st = self.s["stages"].get(stage)
        if not st:
            return f'<p class="skipped">stage {escape(stage)} did not run</p>'
        msg = f": {escape(st['message'])}" if st.get("message") else ""
        return f'<p>Stage <b>{escape(stage)}</b>: {self.n.text(f"stages/{stage}/status", css=True)}{msg}</p>'

    # ------------------------------------------------------------------ sections
    def _verdict(self) -> str:
        status = self.s["status"]
        verdict = ("every design verified and certified" if status == "verified"
                   else "at least one design is not verified, not certified or unstable (exit code 1); the numbers below say which")
        return f'<div class="banner {_status_class(status)}">Status: {self.n.text("status")}, exit code {self.n("exit_code")}: {escape(verdict)}</div>'

    def answer(self) -> str:
        """The first screen: the verdict, the chosen design's gains, its binding limits, the vehicle's checks and the
        assumption that moves the verdicts most; each a block of :meth:`answer_blocks`, whose text the terminal prints too."""
        blocks = self.answer_blocks()
        html = []
        for title, headers, rows, more in blocks[1:]:
            body = _table(headers, rows) if headers else "<ul>" + "".join(f"<li>{r[0]}</li>" for r in rows) + "</ul>"
            html.append(f"<div><h3>{escape(title)}</h3>{body}{f'<p>{more}</p>' if more else ''}</div>")
        return self._verdict() + f"<p>{blocks[0][2][0][0]}</p>" + '<div class="answer">' + "".join(html) + "</div>"

    def answer_blocks(self) -> list[tuple[str, list[str], list[list[str]], str]]:
        """(title, table headers or [] for a list, rows of HTML cells, a note) of the first screen, in order."""
        n = self.n
        chosen = n.get("vehicle_choice/design")
        blocks = [("design", [], [[("The design the study stands behind: <b>" + escape(chosen) + "</b> ("
                                   + n.text("vehicle_choice/reason") + ")") if chosen else
                                  "No design reached the vehicle stage: the stages below say why."]], "")]
        blocks.append(self._answer_gains(chosen))
        blocks.append(self._answer_binding(chosen) if chosen else None)
        blocks.append(self._answer_vehicle(chosen))
        blocks.append(self._answer_assumption())
        return [b for b in blocks if b is not None]

    def _answer_gains(self, chosen):
        n = self.n
        names = ("Ka", "Kv", "Ki", "Kf")
        per_channel = n.get(f"vehicle/{chosen}/gains") if chosen else None
        if isinstance(per_channel, dict) and per_channel and all(isinstance(g, dict) for g in per_channel.values()):
            rows = [[escape(ch)] + [n(f"vehicle/{chosen}/gains/{ch}/{k}", 5) for k in names] for ch in per_channel]
            where = f"{len(rows)} channel{'s' if len(rows) > 1 else ''}"
        elif isinstance(per_channel, dict) and per_channel:  # one set of gains on every magnet (decentralized)
            rows = [["every magnet's loop"] + [n(f"vehicle/{chosen}/gains/{k}", 5) for k in names]]
            where = f"{len(rows)} channel{'s' if len(rows) > 1 else ''}"
        else:
            src = "tune" if chosen == "tuned" else "analytic"
            if n.get(f"{src}/gains") is None:
                return None
            rows = [[src] + [n(f"{src}/gains/{k}", 5) for k in names]]
            where = "one loop" if chosen else "the closed form; no design reached the vehicle stage"
        return (f"Gains ({where})", ["channel", *names], rows, "")

    def _answer_binding(self, chosen):
        """The limits the chosen design holds at their bounds (the tuned one's active limits), value / bound."""
        n = self.n
        cons = n.get("tune/constraints") or []
        if chosen != "tuned" or not cons:
            return ("Binding limits", [], [["none: the design is the closed form, not tuned against the limits (see Constraints)"]], "")
        active = [i for i, c in enumerate(cons) if c.get("active")]
        shown = active[:ANSWER_LIMITS]
        rows = [[escape(cons[i]["name"]), f"{n.limit(f'tune/constraints/{i}/value')} / {n.limit(f'tune/constraints/{i}/bound')}"]
                for i in shown]
        more = (f'and {len(active) - len(shown)} more: <a href="#constraints">Constraints</a>' if len(active) > len(shown) else "")
        if not rows:
            rows = [["none: no limit is at its bound", ""]]
        return (f"Binding limits ({len(active)} of {len(cons)})", ["limit", "value / bound"], rows, more)

    def _answer_vehicle(self, chosen):
        n = self.n
        b = f"vehicle/{chosen}"
        v = n.get(b) if chosen else None
        if not isinstance(v, dict):
            return None
        lines = []
        st = v.get("stability") or {}
        if isinstance(st, dict) and "stable" in st:
            lines.append(f"stability: {n.text(f'{b}/stability/stable')}, spectral abscissa {n(f'{b}/stability/spectral_abscissa', 4)} "
                         f"({n(f'{b}/states')} states, {n.text(f'{b}/form')})")
        if v.get("certificate"):
            lines.append(f"certificate: {n.text(f'{b}/certificate/status', css=True)}, decay rate {n(f'{b}/certificate/decay_rate', 4)}")
        limits = v.get("limits") or []
        if limits:
            met = sum(1 for c in limits if c.get("satisfied"))
            tight = min(range(len(limits)), key=lambda i: limits[i].get("margin_to_bound") if limits[i].get("margin_to_bound") is not None else math.inf)
            lines.append(f"limits at every {self._magnet()}: {met} of {len(limits)} met; tightest {escape(limits[tight]['name'])} "
                         f"{n.limit(f'{b}/limits/{tight}/value')} / {n.limit(f'{b}/limits/{tight}/bound')}")
        runs = (v.get("nonlinear_vehicle") or {}).get("scenarios") or {}
        if runs:
            passed = [k for k, r in runs.items() if r.get("passed")]
            lines.append(f"nonlinear car: {len(passed)} of {len(runs)} scenarios pass"
                         + ("" if len(passed) == len(runs) else " (fails: " + ", ".join(escape(k) for k in runs if k not in passed) + ")"))
        module = v.get("nonlinear") or {}
        if module:
            passed = [k for k, r in module.items() if r.get("passed")]
            lines.append(f"one module on the nonlinear magnet: {len(passed)} of {len(module)} scenarios pass")
        ride = (v.get("ride") or {}).get("module")
        if ride:
            lines.append(f"ride (module, ISO 2631-1): {n.text(f'{b}/ride/module/comfort/reaction')}")
        return ("The vehicle", [], [[line] for line in lines], "")

    def _answer_assumption(self):
        n = self.n
        entries = n.get("assumptions") or []
        first = next((i for i, e in enumerate(entries) if (e.get("sensitivities") or {}).get("moves_measured_figures")), None)
        if first is None:
            return None
        return ("Largest assumption sensitivity", [], [[f"<code>{escape(entries[first]['key'])}</code> {self._assumption_effect(first)}"]],
                '<a href="#assumptions">every assumption, ranked</a>')

    def _assumption_effect(self, i: int) -> str:
        """What one assumed value does over its range, as a predicate ("flips 8 verdicts over its range ..."): the
        verdicts it flips, else the figure it moves most."""
        n = self.n
        a, sens = f"assumptions/{i}", n.get(f"assumptions/{i}/sensitivities")
        points = sens.get("points") or []
        if sens.get("verdict_flips") or sens.get("turns_unstable"):
            flips = sens.get("verdict_flips") or []
            ends = ", ".join(f"{_range_end(p)}: {n(f'{a}/sensitivities/points/{j}/limits_violated')} limits fail"
                             for j, p in enumerate(points) if p.get("limits_violated") is not None)
            unstable = "; the car turns unstable at an end" if sens.get("turns_unstable") else ""
            named = ", ".join(escape(f) for f in flips[:3]) + (f" and {len(flips) - 3} more" if len(flips) > 3 else "")
            return (f"flips {len(flips)} verdict{'s' if len(flips) != 1 else ''} over its range ({ends}{unstable})"
                    + (f": {named}" if flips else ""))
        metric = sens.get("influence_metric")
        ends = ", ".join(f"{_range_end(p)}: {n(f'{a}/sensitivities/points/{j}/metrics/{metric}', 4)}" for j, p in enumerate(points))
        return (f"moves the {escape(_metric_name(metric))} most: {ends} "
                f"(at the problem's value: {n(f'assumption_study/nominal/{metric}', 4)})")

    def summary(self) -> str:
        n, s = self.n, self.s
        rows = [[escape(name), n.text(f"stages/{name}/status", css=True), n(f"stages/{name}/seconds", 3), escape(st.get("message", ""))]
                for name, st in s["stages"].items()]
        return (_table(["stage", "status", "time", "message"], rows)
                + f"<p>Whole run: {n('seconds', 3)}.</p>")

    def problem(self) -> str:
        n, p = self.n, "problem"
        rows = [("name", n.text(f"{p}/name")), ("title", n.text(f"{p}/title")), ("file", n.text(f"{p}/source")),
                ("mode", n.text(f"{p}/mode")), ("digest (file with overrides)", n.text(f"{p}/digest"))]
        a = "analytic"
        plant = [("mass", n(f"{a}/plant/mass")), ("Kz (stiffness)", n(f"{a}/plant/stiffness")),
                 ("KIc (current gain)", n(f"{a}/plant/current_gain")), ("nominal gap", n(f"{a}/plant/gap")),
                 ("nominal ampere-turns", n(f"{a}/plant/ampere_turns")), ("lift force", n(f"{a}/plant/force")),
                 ("plant from", n.text(f"{a}/plant/derivation"))]
        spec = [("damping", n(f"{a}/spec/damping", 6)),
                ("bandwidth", f"{n(f'{a}/spec/bandwidth', 6, show='Hz')} = {n(f'{a}/spec/bandwidth', 6)}"),
                ("coil time constant", n(f"{a}/loop/coil_time_constant", show="ms")),
                ("sensor bandwidth", n(f"{a}/loop/sensor_bandwidth", show="Hz")), ("loop delay", n(f"{a}/loop/delay", show="ms")),
                ("loop states", escape(", ".join(n.get(f"{a}/loop/states") or [])))]
        sc = f"{p}/scenarios"
        scen = [("gust force", f"{n(f'{sc}/gust/force')} for {n(f'{sc}/gust/horizon')}"),
                ("descent", f"{n(f'{sc}/descent/drop')} over {n(f'{sc}/descent/duration')} (simulated {n(f'{sc}/descent/horizon')})"),
                ("step irregularity", f"{n(f'{sc}/step/height')} for {n(f'{sc}/step/horizon')}"),
                ("coil limit", n(f"{p}/limits/coil_ampere_turns"))]
        unc = f"{p}/uncertainty"
        models = [("mass factors", f"{n(f'{unc}/mass_min')} to {n(f'{unc}/mass_max')}"),
                  ("Kz tolerance", n(f"{unc}/stiffness")), ("KIc tolerance", n(f"{unc}/current_gain"))]
        magnet = ""
        if self._coil() == "current swing":  # a normal-conducting magnet: its coil and chopper, one of count magnets
            m = f"{p}/magnet"
            scen[-1] = ("current limit", f"{n(f'{m}/current_limit', show='si')} a coil (the hybrid's control-coil limit does not apply)")
            magnet = (f"<h3>Magnet: normal-conducting, one of {n(f'{m}/count')} on a voltage-limited chopper</h3>" + _pairs([
                ("coil", f"{n(f'{m}/turns')} turns, {n(f'{m}/resistance')}, L0 = {n(f'{m}/inductance')} ({n.text(f'{m}/inductance_from')})"),
                ("at rest", f"I0 = {n(f'{m}/bias_current', show='si')}, R I0 = {n(f'{m}/bias_voltage')}, B0 = {n(f'{m}/bias_flux_density')}"),
                ("limits", f"V_max = {n(f'{m}/voltage_limit')}, I_max = {n(f'{m}/current_limit', show='si')}, "
                           f"B_sat = {n(f'{m}/saturation_flux_density')}"),
                ("current's bandwidth", f"{n(f'{m}/current_bandwidth', show='Hz')} ("
                                        + ("the inner current loop's)" if n.get(f"{m}/current_loop") else "the coil's own R / L0)"))]))
        return ("<h3>Study</h3>" + _pairs(rows) + "<h3>Plant (one magnet loop)</h3>" + _pairs(plant) + magnet
                + "<h3>Specification and loop dynamics</h3>" + _pairs(spec) + "<h3>Scenarios and limits</h3>" + _pairs(scen)
                + "<h3>Model set of the tuning (factors of the nominal plant)</h3>" + _pairs(models))

    def slips(self) -> str:
        n = self.n
        if not self.s["slips"]:
            return (f"<p>Not shown: the worksheet's slips bear on the worksheet's own car and model, and this problem poses "
                    f"{self._car()} in {escape(str(n.get('problem/mode')))} mode.</p>")
        rows = [[n(f"slips/{i}/slip"), escape(sl["worksheet"]), n.text(f"slips/{i}/corrected"),
                 escape(sl["correction"] or "-")] for i, sl in enumerate(self.s["slips"])]
        notes = "".join(f"<li>{escape(t)}</li>" for t in (n.get("analytic/notes") or []))
        mode = n.get("problem/mode")
        lead = ("Physics mode corrects slips 1, 2, 4 and 6 (6 unless the problem sets both inertias); slips 3 and 5 are noted (the numbers use part 2.5 and Kv = 2/wz)."
                if mode == "physics" else "Worksheet mode reproduces the printed numbers, slips included; nothing is corrected.")
        return (f"<p>{escape(lead)}</p>" + _table(["slip", "in the worksheet", "corrected here", "correction applied"], rows)
                + (f"<h3>Notes</h3><ul>{notes}</ul>" if notes else ""))

    def gains(self) -> str:
        n = self.n
        rows = [[k, n(f"analytic/gains/{k}", 6), n(f"tune/gains/{k}", 6)] for k in ("Ka", "Kv", "Ki")]
        rows.append(["Kf", n("analytic/gains/Kf"), n("tune/gains/Kf")])
        rows.append(["omega_z (double zero)", n("analytic/gains/omega_z", 6), n("tune/gains/omega_z", 6)])
        rows.append(["spectral abscissa (nominal)", n("analytic/spectral_abscissa", 6), n("tune/nominal/spectral_abscissa", 6)])
        table = _table(["gain", "closed form", f"tuned ({n.get('tune/status') or 'not run'})"], rows)
        peaks = []
        for name in ("gust", "descent", "step", "combined"):
            a, t = f"analytic/scenarios/{name}", f"tune/nominal/scenarios/{name}"
            peaks.append([name, n(f"{a}/peak_gap_error"), n(f"{t}/peak_gap_error"),
                          n(f"{a}/peak_coil_current"), n(f"{t}/peak_coil_current")])
        return (self.stage_note("tune") + self._channels_lead() + table + "<h3>Peaks on the nominal plant (exact responses)</h3>"
                + _table(["scenario", "gap error, closed form", "gap error, tuned", "coil, closed form", "coil, tuned"], peaks)
                + self._channel_table())

    def _channels_lead(self) -> str:
        """Which channel the tuned column is, when the tuned controller has channels."""
        if not self.n.get("tune/channels"):
            return ""
        return (f"<p>Modal controller (controller.structure = \"modal\"): the tuned column is the "
                f"{self.n.text('tune/gains_channel')} channel; every channel is in the table below.</p>")

    def _channel_table(self) -> str:
        """One row per channel of a modal controller: its mode's factor, its gains, its tuning and its active limits."""
        n = self.n
        channels = n.get("tune/channels") or {}
        if not channels:
            return ""
        rows = []
        for name, ch in channels.items():
            b = f"tune/channels/{name}"
            active = ", ".join(c["name"] for c in ch.get("constraints") or [] if c.get("active")) or "none"
            rows.append([escape(name), n(f"{b}/channel/mass_factor", 4), n(f"{b}/gains/Ka", 6), n(f"{b}/gains/Kv", 6),
                         n(f"{b}/gains/Ki", 6), n(f"{b}/gains/Kf"), n(f"{b}/nominal/spectral_abscissa", 5),
                         n.text(f"{b}/status", css=True), escape(active)])
        return ("<h3>Modal channels (each its own NLP, verified at its own models)</h3><p>Each channel measures one rigid-body mode "
                f"through an orthonormal combination of the {n('problem/car/magnets')} gap sensors and drives it through the same combination of the coils; "
                "its loop is the module loop with the mode's mass factor.</p>"
                + _table(["channel", "mass factor", "Ka", "Kv", "Ki", "Kf", "spectral abscissa", "tuning", "active limits"], rows))

    def constraints(self) -> str:
        n = self.n
        cons = n.get("tune/constraints") or []
        if not cons:
            return self.stage_note("tune") + "<p>No constraints were evaluated (the tuner did not return a design).</p>"
        rows, classes = [], []
        for i, c in enumerate(cons):
            base = f"tune/constraints/{i}"  # each row in its Limit's own unit: nothing is guessed from its name
            rows.append([escape(c["name"]), n.limit(f"{base}/value"), escape("<=" if c.get("sense") == "upper" else ">="),
                         n.limit(f"{base}/bound"), self._when(base, c), n.limit(f"{base}/nlp_value"), n(f"{base}/model"),
                         n.text(f"{base}/active"), n.text(f"{base}/satisfied", css=True)])
            classes.append("violated" if not c.get("satisfied") else ("active" if c.get("active") else ""))
        objective = n.get("tune/objective_name") or ""
        solver = [("status", n.text("tune/status", css=True)),
                  (f"objective ({objective or 'as posed'}, independent check)", n("tune/objective", 6)),
                  ("closed-form mode", n.text("tune/closed_form_mode")), ("solver return status", n.text("tune/solver/return_status")),
                  ("iterations", n("tune/solver/iterations")), ("solve time", n("tune/solver/solve_time_s", 3)),
                  ("build time", n("tune/solver/build_time_s", 3)),
                  ("wall time, every start", n("tune/solver/wall_time_s", 3))]
        return (self.stage_note("tune") + "<p>Each limit re-evaluated independently after the solve (exact responses over the full "
                "horizons, Hamiltonian H-inf for Ms, refined Nyquist crossings for the margins) at every model of the set; the "
                "worst model is shown. Active: the NLP holds the limit at its bound. Red rows are violated.</p>"
                + _table(["limit", "value (worst model)", "", "bound", "at", "NLP value", "model", "active", "satisfied"], rows, classes)
                + "<h3>Solver</h3>" + _pairs(solver))

    def robustness(self) -> str:
        n = self.n
        fields = [("Ms = max |S|", "Ms", None), ("at", "Ms_frequency", None), ("lower gain margin", "gain_margin_lower", None),
                  ("upper gain margin", "gain_margin_upper", None), ("phase margin", "phase_margin", None),
                  ("gain crossover", "crossover_frequency", None), ("delay margin", "delay_margin", "ms")]
        channels = list(n.get("robustness/tuned/channels") or {})
        rows = [[label, n(f"robustness/analytic/{key}", show=show), n(f"robustness/tuned/{key}", show=show),
                 n(f"tune/robustness/{key}", show=show)]
                + [n(f"robustness/tuned/channels/{c}/{key}", show=show) for c in channels] for label, key, show in fields]
        # Every column names its delay model: this stage and the tuner's check both use the exact e^{-jwT}.
        # The tuner's robustness is margins(loop without delay, delay=T): exact whenever its delay is set.
        tuner = (n.text("tune/robustness/delay_model") if n.get("tune/robustness/delay_model") else
                 escape("exact e^{-jwT} (Nyquist)" if (n.get("tune/robustness/delay") or 0) > 0 else "no delay"))
        rows.append(["delay model", n.text("robustness/analytic/delay_model"), n.text("robustness/tuned/delay_model"), tuner]
                    + [n.text(f"robustness/tuned/channels/{c}/delay_model") for c in channels])
        return (self.stage_note("robustness") + "<p>Loop broken at the magnet's ampere-turns (the one physical actuator). "
                "A gain margin shown n/a does not exist (no phase crossover on that side)."
                + (" A modal design closes one loop per channel, each at its own plant (nominal): one column each." if channels else "")
                + "</p>" + _table(["", "closed form (nominal)", "tuned (nominal)", "tuned (worst model)"]
                                  + [f"{escape(c)} (nominal)" for c in channels], rows) + self.figures("robustness"))

    def certificate(self) -> str:
        n = self.n
        certs = n.get("certificate") or {}
        parts = [self.stage_note("certificate")]
        for design in certs:
            channels = (certs[design] or {}).get("channels") or {}
            if channels:  # a modal design: the verdict, then every channel's loop as its own certificate
                b = f"certificate/{design}"
                parts.append(f"<h3>{escape(design)} design (modal)</h3>" + _pairs([
                    ("status", n.text(f"{b}/status", css=True)), ("slowest channel's decay rate", n(f"{b}/decay_rate", 6)),
                    ("scope", n.text(f"{b}/scope"))]))
                parts += [self._certificate_of(f"{b}/channels/{label}", label, "h4") for label in channels]
                continue
            parts.append(self._certificate_of(f"certificate/{design}", f"{design} design", "h3"))
        return "".join(parts) + self._vehicle_decay_origin() + self._assumptions()

    def _judged_vehicle(self) -> str | None:
        """Path of the vehicle design the study stands behind (vehicle_choice), else the first with a certificate."""
        n = self.n
        designs = n.get("vehicle") or {}
        chosen = n.get("vehicle_choice/design")
        if chosen in designs:
            return f"vehicle/{chosen}"
        return next((f"vehicle/{d}" for d, v in designs.items() if isinstance(v, dict) and v.get("certificate")), None)

    def _vehicle_decay_origin(self) -> str:
        """What sets the car's certified decay rate, whether the controller acts on it, and what holds and damps it."""
        n = self.n
        b = self._judged_vehicle()
        if b is None or not isinstance(n.get(f"{b}/certificate/decay_rate_origin"), dict):
            return ""
        o = f"{b}/certificate/decay_rate_origin"
        rows = [("certified decay rate of the car", n(f"{b}/certificate/decay_rate", 6)),
                ("set by the slowest pair", f"{n(f'{o}/eigenvalue/re', 6)} +- {n(f'{o}/eigenvalue/im', 6)}j "
                                            f"({n(f'{o}/eigenvalue/im', 4, show='Hz')})"),
                ("its motion", f"{n(f'{o}/dominant_share', 6)} of its kinetic energy in {n.text(f'{o}/dominant_mode')}"),
                ("does the controller act on it", n.text(f"{o}/controller_acts_on_it", css=False)),
                ("what holds it", ", ".join(f"{escape(k)} {n(f'{o}/held_by/{k}', 3)}" for k in n.get(f"{o}/held_by") or {})),
                ("what damps it", ", ".join(f"{escape(k)} {n(f'{o}/damped_by/{k}', 3)}" for k in n.get(f"{o}/damped_by") or {})),
                ("why", n.text(f"{o}/why"))]
        return (f"<h3>On {self._car()}, {escape(str(n.get(f'{b}/form') or ''))} ({escape(b.split('/', 1)[1])} design): "
                "what sets the certified decay rate</h3>" + _pairs(rows)
                + "<p>Shares of the mode's passive elastic energy and dissipation, read from its eigenvector. How the rate moves "
                  'with each assumed value: <a href="#assumptions">the assumptions, ranked</a>.</p>')

    def _assumptions(self) -> str:
        """Every assumed value, what rests on it, and how far each verdict moves over its range, ranked by influence."""
        n = self.n
        entries = n.get("assumptions") or []
        if not entries:
            return ""
        study = n.get("assumption_study") or {}
        rows = []
        for i, entry in enumerate(entries):
            a = f"assumptions/{i}"
            value = ", ".join(map(str, entry["value"])) if isinstance(entry["value"], list) else str(entry["value"])
            sens = entry.get("sensitivities")
            cells = [f"<code>{escape(entry['key'])}</code> = {escape(value)}", escape(entry["why"])]
            if not sens or sens.get("failure"):
                why = escape(sens["failure"]) if sens and sens.get("failure") else "not measured (the vehicle stage did not run)"
                cells += [f'<span class="na">{why}</span>', "", "", ""]
            else:
                points = sens.get("points") or []
                decay = ", ".join(f"{_range_end(p)}: " + (escape(p["failure"]) if p.get("failure") else
                                                          n(f"{a}/sensitivities/points/{j}/metrics/decay_rate", 4))
                                  for j, p in enumerate(points))
                worst = ", ".join(f"{_range_end(p)}: {n(f'{a}/sensitivities/points/{j}/metrics/worst_limit_margin', 3)}"
                                  f" ({n(f'{a}/sensitivities/points/{j}/limits_violated')} failing)"
                                  for j, p in enumerate(points) if not p.get("failure"))
                if any("vehicle_worst_limit_margin" in (p.get("metrics") or {}) for p in points):
                    worst += "; the car's, every magnet: " + ", ".join(
                        f"{_range_end(p)}: {n(f'{a}/sensitivities/points/{j}/metrics/vehicle_worst_limit_margin', 3)}"
                        for j, p in enumerate(points) if not p.get("failure"))
                if not sens.get("moves_measured_figures"):
                    effect = "moves none of the measured figures"
                elif sens.get("verdict_flips") or sens.get("turns_unstable"):
                    effect = self._assumption_effect(i)
                else:
                    effect = (f"{n(f'{a}/sensitivities/largest_change', 3)} "
                              f"({escape(_metric_name(sens.get('influence_metric')))})")
                cells += [decay, worst, n(f"{a}/sensitivities/log_derivative/decay_rate", 3), effect]
            cells.append(escape(entry["verdicts"]))
            rows.append(cells)
        what = (f"<p>Each assumed value moved over its range (the entry's <code>low</code> and <code>high</code>, else x0.5 and "
                f"x2), every other key as given, the {escape(str(study.get('design', 'chosen')))} design's gains held: the car's "
                "decay rate -max Re(lambda) of its certified loop (negative: the car is unstable there), the worst relative margin "
                "of any limit of the pure check (negative: violated) and, at the ends, of the car's limits at every magnet on the "
                "problem's own delay model; d(decay rate)/d(ln value) by a central difference over +-1 %. Ranked by influence: a limit whose verdict flips (or a car that turns unstable) first, then the "
                "largest change over the range, relative for the decay rate, absolute for a margin. Not measured per "
                f"point: {escape(str(study.get('not_measured', '')))}.</p>") if study else ""
        return ('<h3 id="assumptions">Assumptions, and what rests on each (ranked by influence)</h3>'
                "<p>Numbers that carry verdicts and have no published source.</p>" + what
                + _table(["assumed value", "why", "decay rate over the range", "worst limit margin over the range",
                          "d rate / d ln value", "what it does", "verdicts that rest on it"], rows))

    def _certificate_of(self, b: str, title: str, heading: str) -> str:
        """One loop's certificate: decay rate with its exact verification, H-inf bounds, the robust and the largest box."""
        n = self.n
        rows = [("status", n.text(f"{b}/status", css=True)), ("certified", n.text(f"{b}/certified")),
                ("certified decay rate", n(f"{b}/decay_rate", 6)), ("spectral abscissa", n(f"{b}/spectral_abscissa", 6)),
                ("verification", f"{n.text(f'{b}/verification/method')}, passed {n.text(f'{b}/verification/passed')}, "
                                 f"margin {n(f'{b}/verification/margin')}"),
                ("solver", f"{n.text(f'{b}/solver/name')} {n.text(f'{b}/solver/status')} in {n(f'{b}/solver/time_s', 3)}")]
        for key in ("gust_to_gap", "guideway_to_coil"):
            if n.get(f"{b}/hinf/{key}") is not None:  # gains from an input to an output: in SI, not as a controller's Kf
                rows.append((f"H-inf {key.replace('_', ' ')}", f"bound {n(f'{b}/hinf/{key}/bound', show='si')}, "
                                                               f"exact {n(f'{b}/hinf/{key}/exact', show='si')}"))
        if isinstance(n.get(f"{b}/robust"), dict):
            r = f"{b}/robust"
            rows.append(("robust decay rate over the box", f"{n.text(f'{r}/status', css=True)}, "
                         f"{n(f'{r}/decay_rate', 6)} on {n(f'{r}/n_vertices')} vertices"))
            rows.append(("uncertainty box (factors)", self._box(f"{r}/box/factors")))
            lb = f"{r}/largest_box"
            if isinstance(n.get(lb), dict):
                found = n.get(f"{lb}/scale") is not None and isinstance(n.get(f"{lb}/box/factors"), dict)
                rows.append(("largest certifiable box", n.text(f"{lb}/status", css=True) + (
                    f": scale {n(f'{lb}/scale')} of the problem's box, factors {self._box(f'{lb}/box/factors')}" if found else "")))
        if n.get(f"{b}/failed"):
            rows.append(("failed", escape(", ".join(map(str, n.get(f"{b}/failed"))))))
        for key in ("scope", "reason"):
            if n.get(f"{b}/{key}"):
                rows.append((key, n.text(f"{b}/{key}")))
        return f"<{heading}>{escape(title)}</{heading}>" + _pairs(rows)

    def _box(self, path: str) -> str:
        factors = self.n.get(path) or {}
        return "; ".join(f"{escape(k)} {self.n(f'{path}/{k}/0')} to {self.n(f'{path}/{k}/1')}"
                         for k, v in factors.items() if isinstance(v, list) and len(v) == 2)

    def responses(self) -> str:
        return (self.stage_note("analytic") + self.figures("analytic") + self.figures("tune"))

    def vehicle(self) -> str:
        n = self.n
        parts = [self.stage_note("vehicle")]
        if n.get("vehicle_choice"):
            parts.append(f"<p>Design judged on the vehicle: {n.text('vehicle_choice/design')} ({n.text('vehicle_choice/reason')}); "
                         "the other designs are shown for comparison.</p>")
        parts.append(self._structures())
        for design, v in (n.get("vehicle") or {}).items():
            b = f"vehicle/{design}"
            sa = f"{b}/stability/spectral_abscissa" if isinstance(v.get("stability"), dict) else f"{b}/spectral_abscissa"
            rows = [("verdict", n.text(f"{b}/status", css=True)), ("form", n.text(f"{b}/form")),
                    ("controller", n.text(f"{b}/structure")), ("states", n(f"{b}/states")),
                    ("spectral abscissa", n(sa, 6)),
                    ("certificate", f"{n.text(f'{b}/certificate/status', css=True)}, decay rate {n(f'{b}/certificate/decay_rate', 6)}")]
            if v.get("lift"):
                rows.append(("heave per unit gap shift", f"{n(f'{b}/lift/heave_per_gap', 6)} (1/cos cant = {n(f'{b}/lift/expected_heave_per_gap', 6)})"))
            rows += [("failure", n.text(f"{b}/failures/{i}")) for i in range(len(v.get("failures") or []))]
            parts.append(f"<h3>{escape(design)} gains</h3>" + _pairs(rows))
            motions = v.get("motions") or {}
            if motions:
                mrows = []
                for scen, m in motions.items():
                    cells = [f"{escape(k)} {n(f'{b}/motions/{scen}/{k}/peak')} at "
                             f"{n(f'{b}/motions/{scen}/{k}/time')}" for k in m if isinstance(m[k], dict) and "peak" in m[k]]
                    if not cells:
                        continue
                    mrows.append([escape(scen), "; ".join(cells)])
                parts.append("<h4>Body motion (peak |value|)</h4>" + _table(["scenario", "peaks"], mrows))
            else:
                parts.append("<p>No body responses: the vehicle loop is not stable, so they would diverge.</p>")
            parts.append(self._vehicle_modes(b, v) + self._vehicle_limits(b, v))
            nl = v.get("nonlinear") or {}
            if nl:
                nrows = [[escape(scen), n(f"{b}/nonlinear/{scen}/min_gap"), n(f"{b}/nonlinear/{scen}/peak_coil_current"),
                          n.text(f"{b}/nonlinear/{scen}/saturated"), n.text(f"{b}/nonlinear/{scen}/passed", css=True),
                          escape(r.get("failure") or "")] for scen, r in nl.items()]
                parts.append("<h4>One module on the nonlinear magnet</h4>"
                             + _table(["scenario", "min gap", "peak coil", "saturated", "passed", "failure"], nrows))
            parts.append(self._nonlinear_vehicle(b, v))
            ride = (v.get("ride") or {}).get("module")
            if ride:
                r = f"{b}/ride/module"
                parts.append(f"<h4>Ride quality at {n(f'{r}/speed')} (module)</h4>" + _pairs([
                    ("RMS gap error", f"{n(f'{r}/exact/rms_gap_error')} (Monte Carlo {n(f'{r}/monte_carlo/rms_gap_error')})"),
                    ("RMS coil current", f"{n(f'{r}/exact/rms_coil_current')} (Monte Carlo {n(f'{r}/monte_carlo/rms_coil_current')})"),
                    ("RMS acceleration", n(f"{r}/exact/rms_acceleration")),
                    ("Wk-weighted RMS acceleration", f"{n(f'{r}/exact/weighted_rms_acceleration')}: {n.text(f'{r}/comfort/reaction')} (ISO 2631-1)")]))
            parts.append(self._frame_body_trade(b, v))
        return "".join(parts) + self.figures("vehicle")

    def _frame_body_trade(self, b: str, v: dict) -> str:
        """A vehicle on levitation frames: the frames' gap error against the body's acceleration as the gap loops stiffen."""
        n = self.n
        trade = (v.get("ride") or {}).get("frame_body_trade")
        if not trade:
            return ""
        t = f"{b}/ride/frame_body_trade"
        rows = []
        for i, point in enumerate(trade["points"]):
            p = f"{t}/points/{i}"
            if point.get("stable"):
                rows.append([n(f"{p}/bandwidth_factor", 3), n(f"{p}/bandwidth_hz", 4), n(f"{p}/rms_gap_error"), n.text(f"{p}/worst_magnet"),
                             n(f"{p}/rms_body_acceleration"), n(f"{p}/weighted_rms_body_acceleration"), n.text(f"{p}/comfort")])
            else:
                rows.append([n(f"{p}/bandwidth_factor", 3), n(f"{p}/bandwidth_hz", 4), "unstable" if "reason" not in point else
                             n.text(f"{p}/reason"), "", "", "", ""])
        return (f"<h4>Frame gap error against body acceleration at {n(f'{t}/speed')}</h4><p>{n.text(f'{t}/what')}.</p>"
                + _table(["x spec.bandwidth", "bandwidth", "worst RMS gap error", "at magnet", "body RMS heave acceleration",
                          "Wk-weighted", "comfort (ISO 2631-1)"], rows))

    def _nonlinear_vehicle(self, b: str, v: dict) -> str:
        """The car on the nonlinear magnets: every vehicle scenario, and the agreement with the linear loop."""
        n = self.n
        nv = v.get("nonlinear_vehicle") or {}
        runs = nv.get("scenarios") or {}
        if nv.get("skipped"):
            return f"<h4>{self._car(True)} on the nonlinear magnets</h4><p>Not run: {self.n.text(f'{b}/nonlinear_vehicle/skipped')}.</p>"
        if not runs:
            return ""
        rows = []
        for scen, r in runs.items():
            c = f"{b}/nonlinear_vehicle/scenarios/{scen}"
            rows.append([escape(scen), n(f"{c}/worst_min_gap"), n(f"{c}/worst_peak_gap_error"),
                         n(f"{c}/worst_peak_coil_current"), n.text(f"{c}/any_saturated"),
                         n.text(f"{c}/passed", css=True), escape(r.get("failure") or "")])
        agreement = []
        for scen in ((nv.get("small_signal") or {}).get("scenarios") or {}):
            c = f"{b}/nonlinear_vehicle/small_signal/scenarios/{scen}"
            agreement.append(f"{escape(scen)} x {n(f'{c}/scale')}: gap {n(f'{c}/gap_error', 2)}, coil {n(f'{c}/coil', 2)}")
        s = f"{b}/nonlinear_vehicle/small_signal"
        return (f"<h4>{self._car(True)} on the nonlinear magnets (coupled rigid body, K I^2/z^2 at each {self._magnet()}, "
                + ("its circuit on a chopper, voltage and current clipped" if self._coil() == "current swing" else "coils clipped") + ")</h4>"
                + _table(["scenario", "smallest gap (worst module)", "peak |gap error|", f"peak {self._coil()}", "saturated", "passed",
                          "failure"], rows)
                + (f"<p>Agreement with the linear coupled loop on small inputs ({n.text(f'{s}/measure')}; tolerance "
                   f"{n(f'{s}/tolerance')}): " + "; ".join(agreement) + f", {n.text(f'{s}/agrees', css=True)}.</p>" if agreement else ""))

    def _structures(self) -> str:
        """Every design on the vehicle side by side: structure, stability, certificate, marginal modes, worst module, ride."""
        n = self.n
        designs = n.get("vehicle") or {}
        if len(designs) < 2:
            return ""
        head = ["", *(f"{escape(d)} ({escape(str(v.get('structure', 'decentralized')))})" for d, v in designs.items())]

        def row(label, cell):
            return [label, *(cell(f"vehicle/{d}", v) for d, v in designs.items())]

        def worst(si_unit):  # the vehicle's limits are gap errors (m) and coil ampere-turns (A): told apart by unit
            def cell(b, v):
                hits = [(i, c) for i, c in enumerate(v.get("limits") or []) if c["unit"] == si_unit]
                if not hits:
                    return '<span class="na">n/a</span>'
                i, c = max(hits, key=lambda ic: ic[1]["value"] / ic[1]["bound"] if ic[1]["bound"] else 0.0)
                key = c.get("key") or {}
                where = ", ".join(str(v) for v in (key.get("scenario"), f"module {key['module']}" if key.get("module") else None) if v)
                return f"{n.limit(f'{b}/limits/{i}/value')} ({escape(where)})"
            return cell

        rows = [row("verdict", lambda b, v: n.text(f"{b}/status", css=True)),
                row("states", lambda b, v: n(f"{b}/states")),
                row("spectral abscissa", lambda b, v: n(f"{b}/stability/spectral_abscissa", 5)),
                row("certificate", lambda b, v: f"{n.text(f'{b}/certificate/status', css=True)}, {n(f'{b}/certificate/decay_rate', 5)}"),
                row("marginal (force-free) integrators", lambda b, v: n(f"{b}/stability/marginal_modes/count")),
                row("worst gap error, any scenario", worst("m")),
                row(f"worst {self._coil()}, any scenario", worst("A")),
                row("RMS gap error, heave in unison at speed", lambda b, v: n(f"{b}/ride/vehicle_heave_in_unison/exact/rms_gap_error")),
                row("Wk-weighted RMS acceleration", lambda b, v: n(f"{b}/ride/vehicle_heave_in_unison/exact/weighted_rms_acceleration"))]
        return ("<h3>Controller structures side by side on the vehicle</h3><p>Decentralized: one loop per magnet, "
                f"{n('problem/car/magnets')} of them. Modal: one loop per actuated rigid-body mode, allocated back to the modules. Each column is the full "
                "coupled loop (the decentralized one on its quotient by the force-free integrators).</p>" + _table(head, rows))

    def _vehicle_modes(self, b: str, v: dict) -> str:
        """The exact modal loops of the coupled vehicle: factors and each loop's slowest pole."""
        n = self.n
        modes = (v.get("modes") or {}).get("modes") or []
        if not modes:
            return ""
        rows = [[escape(m["name"]), n(f"{b}/modes/modes/{i}/mass_factor", 4), n(f"{b}/modes/modes/{i}/stiffness_factor", 4),
                 n(f"{b}/modes/modes/{i}/states"), n(f"{b}/modes/modes/{i}/spectral_abscissa", 6),
                 n(f"{b}/modes/modes/{i}/frequency_hz", 4)] for i, m in enumerate(modes)]
        ff = f"{b}/modes/force_free/copies"
        drift = ""
        wander = ((v.get("stability") or {}).get("marginal_modes") or {}).get("wander_at_speed")
        if wander and wander.get("bounded"):
            worst = int(max(range(len(wander["rms_force_free_sc_ampere_turns"])), key=lambda i: wander["rms_force_free_sc_ampere_turns"][i]))
            w = f"{b}/stability/marginal_modes/wander_at_speed"
            drift = (f" On the rough guideway at {n(f'{w}/speed')} they wander with a finite RMS (every module meets the same "
                     f"rail height at low frequency): up to {n(f'{w}/rms_force_free_sc_ampere_turns/{worst}')} of "
                     f"superconducting ampere-turns at module {worst + 1}.")
        elif wander:
            drift = " On the rough guideway at speed they drift without bound."
        free = (f"<p>Plus {n(ff)} copies of the bare controller on the force-free module combinations "
                f"(each with an integrator at 0: the marginal modes).{drift}</p>") if n.get(ff) else (
                "<p>No controller on the force-free module combinations (modal controller): no marginal mode, nothing to drift.</p>")
        approximate = (v.get("modes") or {}).get("approximate")
        heading = ("<h4>Modal loops (exact: the coupled loop's eigenvalues are their union)</h4>" if not approximate else
                   f"<h4>Modal loops (approximate)</h4><p>{n.text(f'{b}/modes/approximate')}.</p>")
        return heading + _table(["mode", "mass factor", "stiffness factor", "states", "spectral abscissa", "at"], rows) + free + self._unactuated(b, v)

    def _unactuated(self, b: str, v: dict) -> str:
        """The coordinates no channel acts on, and what holds and damps them."""
        n = self.n
        free = (v.get("modes") or {}).get("unactuated") or []
        if not free:
            return ""
        u = f"{b}/modes/unactuated"
        rows = [[n.text(f"{u}/{i}/coordinate"), n.text(f"{u}/{i}/motion"), n.text(f"{u}/{i}/held_by"), n(f"{u}/{i}/passive_stiffness"),
                 n(f"{u}/{i}/passive_damping"), n(f"{u}/{i}/frequency_hz", 4), n(f"{u}/{i}/damping_ratio", 3)] for i in range(len(free))]
        return ("<h4>Motions no channel acts on</h4><p>Each held by passive springs alone; its frequency and damping ratio on "
                "its own springs, the other coordinates held still.</p>"
                + _table(["coordinate", "motion", "held by", "stiffness", "damping", "frequency", "damping ratio"], rows))

    def _vehicle_limits(self, b: str, v: dict) -> str:
        """The problem's gap and coil limits at the worst module of every vehicle scenario, and the per-module peaks."""
        n = self.n
        limits = v.get("limits") or []
        if not limits:
            return ""
        rows, classes = [], []
        for i, c in enumerate(limits):
            rows.append([escape(c["name"]), n.limit(f"{b}/limits/{i}/value"), n.limit(f"{b}/limits/{i}/bound"),
                         self._when(f"{b}/limits/{i}", c), n.text(f"{b}/limits/{i}/satisfied", css=True),
                         n.text(f"{b}/limits/{i}/delay_model")])
            classes.append("" if c.get("satisfied") else "violated")
        per = []
        for scen, m in (v.get("motions") or {}).items():
            pm = m.get("per_module") if isinstance(m, dict) else None
            if pm:
                gaps = ", ".join(n(f"{b}/motions/{scen}/per_module/gap_error/{i}/peak") for i in range(len(pm["gap_error"])))
                coils = ", ".join(n(f"{b}/motions/{scen}/per_module/coil/{i}/peak") for i in range(len(pm["coil"])))
                per.append([escape(scen), gaps, coils])
        step = f"{b}/motions/step_passing/on_the_problems_delay_model"
        before = ", ".join(f"{escape(r['name'])} {n.limit(f'{step}/{i}/value')}" for i, r in enumerate(n.get(step) or []))
        return (f"<h4>Limits at every {self._magnet()} (worst {self._magnet()} shown; value <= bound, no tolerance)</h4>"
                + _table(["limit", "value", "bound", "at", "satisfied", "delay model"], rows, classes)
                + (f"<p>The passing step on the problem's own delay model "
                   f"({escape(str((n.get(step) or [{}])[0].get('delay_model', '')))}), before its refinement to the exact "
                   f"delay: {before}.</p>" if before else "")
                + (f"<h4>Peaks per {self._magnet()} 1..{n.get('problem/car/magnets')}</h4>" + _table(["scenario", "|gap error|", f"|{self._coil()}|"], per) if per else ""))

    def sweep(self) -> str:
        n = self.n
        if not n.get("problem/has_sweep"):
            return self.stage_note("sweep") + "<p>This problem has no <code>[sweep]</code> table.</p>"
        rows = [("status", n.text("sweep/status", css=True)), ("points", n("sweep/points")), ("computed", n("sweep/computed")),
                ("resumed", n("sweep/skipped")), ("time", n("sweep/seconds", 3))]
        for i, axis in enumerate(n.get("sweep/grid/axes") or []):
            rows.append((f"axis {i + 1}: {axis['key']}", f"{n(f'sweep/grid/axes/{i}/points')} points from "
                         f"{n.limit(f'sweep/grid/axes/{i}/from')} to {n.limit(f'sweep/grid/axes/{i}/to')}"))
        for k in (n.get("sweep/status_counts") or {}):
            rows.append((f"points {k}", n(f"sweep/status_counts/{k}")))
        return self.stage_note("sweep") + _pairs(rows) + self.figures("sweep")

    def export(self) -> str:
        n = self.n
        if n.get("export") is None:
            return self.stage_note("export") + "<p>Without a <code>[controller]</code> table the run makes no digital controller.</p>"
        fields = [("Ms", "Ms", None), ("phase margin", "phase_margin", None), ("delay margin", "delay_margin", "ms"),
                  ("lower gain margin", "gain_margin_lower", None), ("upper gain margin", "gain_margin_upper", None)]
        margins = _table(["nominal plant", "continuous (the same gains)", "digital (the C's law, Tustin pre-warped)"],
                         [[label, n(f"export/continuous/{key}", show=show), n(f"export/discrete/{key}", show=show)]
                          for label, key, show in fields]
                         + [["largest |eigenvalue|", "", n("export/spectral_radius", 7)]])
        channels = list(n.get("export/channels") or {})
        if channels:  # a modal controller: the table above is the lead channel's; every channel at its own plant here
            margins += _table(["channel (its nominal plant)", "Ms continuous | digital", "phase margin continuous | digital", "largest |eigenvalue|"],
                              [[escape(c)] + [f"{n(f'export/channels/{c}/continuous/{key}')} | {n(f'export/channels/{c}/discrete/{key}')}"
                                              for key in ("Ms", "phase_margin")]
                               + [n(f"export/channels/{c}/spectral_radius", 7)] for c in channels])
        labels = list(n.get("export/designs") or {})
        names = list(dict.fromkeys(r["name"] for k in labels for r in n.get(f"export/designs/{k}/limits") or []))
        rows, classes = [], []
        for name in names:
            cells, bad = [escape(name)], False
            for k in labels:
                found = [i for i, r in enumerate(n.get(f"export/designs/{k}/limits")) if r["name"] == name]
                if not found:
                    cells.append('<span class="na">-</span>')
                    continue
                base = f"export/designs/{k}/limits/{found[0]}"
                cells.append(n.limit(f"{base}/value") + ("" if n.get(f"{base}/satisfied") else ' <span class="failed">not met</span>'))
                bad = bad or not n.get(f"{base}/satisfied")
            rows.append(cells)
            classes.append("violated" if bad else "")
        designs = _table(["limit (worst model of the set)"] + [escape(k) for k in labels], rows, classes)
        h, t = "export/host", "export/target"
        proofs = [("sample rate", n("export/sample_rate_hz") + ", computation delay " + n("export/computation_delay") + " sample(s)"),
                  ("host (cc, double)", f"{n.text(f'{h}/status', css=True)}: max relative error {n(f'{h}/max_relative_error')} "
                                        f"(tolerance {n(f'{h}/tolerance')})"),
                  ("host (cc, float)", f"max relative error {n(f'{h}/float_max_relative_error')} (bound {n(f'{h}/float_bound')})"),
                  ("Cortex-M4F under QEMU", f"{n.text(f'{t}/status', css=True)}: max {n(f'{t}/max_ulp')} from Python's float32 "
                                            f"(bound {n(f'{t}/ulp_bound')}), {n(f'{t}/steps')} steps"),
                  ("step size", f"flash {n(f'{t}/flash')}, static RAM {n(f'{t}/ram')}, stack {n(f'{t}/stack')}"),
                  ("flops per step", n("export/flops/total")),
                  *[(f"inter-sample check ({k})", f"fine run equals the discrete model to {n(f'export/inter_sample/{k}/sample_mismatch', 2)} "
                                                  f"(tolerance {n(f'export/inter_sample/{k}/tolerance')}); gap beyond its largest sample "
                                                  f"by {n(f'export/inter_sample/{k}/gap_excess', 2)} (relative)")
                    for k in (n.get("export/inter_sample") or {})],
                  ("lowest sample rate meeting every limit", "; ".join(
                      f"{who}: " + (n(f"export/sweep/{key}", 6) if n.get(f"export/sweep/{key}") else "none in the sweep")
                      for who, key in (("every model", "lowest_rate_meeting_limits_hz"), ("nominal plant", "lowest_rate_meeting_limits_nominal_hz"))))]
        notes = "".join(f"<li>{escape(m)}</li>" for m in n.get("export/messages") or [])
        return (self.stage_note("export") + f"<p>The C is the <b>{n.text('export/exported')}</b> design.</p>" + margins
                + self._export_car() + "<h3>Designs side by side</h3>" + designs + self._sampled_tuning() + "<h3>The C and its proofs</h3>"
                + _pairs(proofs) + (f"<h3>Notes</h3><ul>{notes}</ul>" if notes else "") + self.figures("export"))

    def _export_car(self) -> str:
        """The exported law on the car: every physical scenario, linear and nonlinear, worst magnet."""
        n = self.n
        car = n.get("export/car/scenarios")
        if not car:
            return ""
        if n.get("export/law/chopper"):
            return self._export_chopper_car(car)
        rows = []
        for scen, models in car.items():
            for model in models:
                b = f"export/car/scenarios/{scen}/{model}"
                coil = n.get(f"{b}/peak_coil_current")
                worst = max(range(len(coil)), key=lambda i: coil[i])
                gap = n.get(f"{b}/peak_gap_error")
                g = max(range(len(gap)), key=lambda i: gap[i])
                ramp = n.get(f"{b}/peak_sc_ramp_rate")
                r = max(range(len(ramp)), key=lambda i: ramp[i])
                smallest = ""
                if n.get(f"{b}/min_gap"):
                    mg = n.get(f"{b}/min_gap")
                    m = min(range(len(mg)), key=lambda i: mg[i])
                    smallest = f"{n(f'{b}/min_gap/{m}')} (module {m + 1})"
                rows.append([escape(scen), escape(model), f"{n(f'{b}/peak_coil_current/{worst}')} (module {worst + 1})",
                             n.text(f"{b}/saturated"), f"{n(f'{b}/peak_gap_error/{g}')} (module {g + 1})",
                             f"{n(f'{b}/peak_sc_ramp_rate/{r}')} (module {r + 1})", smallest or '<span class="na">-</span>'])
        return (f"<h3>The exported law on {self._car()}</h3>"
                f"<p>The physical scenarios on the linear sampled-data car and on its {n.get('problem/car/magnets')} nonlinear magnets, the law in the loop "
                f"(delay: {escape(n.get('export/car/delay_model') or '')}). Worst module of each; every module's peaks are in "
                "summary.json (export/car), and the per-module limits (rows \"car (...)\") are in the verdict.</p>"
                + _table(["scenario", "car", "peak coil current", "saturated", "peak gap error", "peak SC ramp rate", "smallest air gap"], rows))

    def _export_chopper_car(self, car: dict) -> str:
        """The exported law of a normal-conducting magnet on the linear sampled-data car: worst magnet of each signal."""
        n = self.n

        def worst(b, key):
            values = n.get(f"{b}/{key}")
            i = max(range(len(values)), key=lambda k: values[k])
            return f"{n(f'{b}/{key}/{i}')} ({self._magnet()} {i + 1})"

        rows = [[escape(scen), escape(model), worst(b, "peak_chopper_command"), n.text(f"{b}/saturated"), worst(b, "peak_gap_error"),
                 worst(b, "peak_current_swing_unsaturated"), worst(b, "peak_voltage_unsaturated"), worst(b, "peak_current_rate_unsaturated")]
                for scen, models in car.items() for model in models for b in [f"export/car/scenarios/{scen}/{model}"]]
        return (f"<h3>The exported law on {self._car()}</h3>"
                f"<p>The physical scenarios on the linear sampled-data car, the law in the loop (delay: "
                f"{escape(n.get('export/car/delay_model') or '')}); {escape(n.get('export/car/nonlinear_skipped') or '')}. "
                f"Worst {self._magnet()} of each; every one's peaks are in summary.json (export/car), and the per-magnet limits "
                "(rows \"car (...)\", on the law unsaturated) are in the verdict.</p>"
                + _table(["scenario", "car", "peak chopper command", "saturated", "peak gap error", "current swing", "voltage swing",
                          "current rate"], rows))

    def _sampled_tuning(self) -> str:
        """The tuner driven against the sampled loop: each NLP solve, the bounds it held and the sampled loop's verdict."""
        n, base = self.n, "export/designs/tuned_for_sampling"
        iterations = n.get(f"{base}/iterations")
        if not iterations:
            return ""
        per_channel = iterations if isinstance(iterations, dict) else {"": iterations}
        rows = []
        for channel, its in per_channel.items():
            for i, it in enumerate(its):
                b = f"{base}/iterations/{channel}/{i}" if channel else f"{base}/iterations/{i}"
                held = "; ".join(f"{escape(name)} {n.limit(f'{b}/nlp_bounds/{name}/nlp_bound')} "
                                 f"(x{n(f'{b}/nlp_bounds/{name}/factor', 6)})" for name in (it.get("nlp_bounds") or {}))
                rows.append([escape(channel or "-"), n(f"{b}/iteration"), n.text(f"{b}/tuner_status", css=True), held or "the limits",
                             escape(it.get("worst_limit") or "-"), n(f"{b}/worst_margin_to_bound", 3),
                             escape(", ".join(it.get("missed") or []) or "none")])
        return ("<h3>Tuned against the sampled loop</h3>"
                f"<p>Status {n.text(f'{base}/status', css=True)}: every limit met on the sampled loop, exactly: "
                f"{n.text(f'{base}/verified', css=True)}. Each row is one NLP solve on the delay-shifted loop; where its gains "
                "missed a limit on the sampled loop, that limit's bound is tightened by how optimistic the NLP was and the NLP "
                "re-solved warm. Margin to bound: relative, negative past it.</p>"
                + _table(["channel", "solve", "NLP", "bounds the NLP held", "worst sampled limit", "margin to bound", "missed"], rows))

    def files(self) -> str:
        items = [("report.html", "this page (figures inline)"), ("summary.json", "every number above, SI, with a units map"),
                 ("problem.toml", "the exact problem, --set overrides applied"), ("figures/", "each figure as PNG and SVG")]
        if self.n.get("problem/has_sweep"):
            items += [("sweep.sqlite", "the sweep, one row per point"), ("sweep.csv", "the same table as CSV")]
        names = sorted(f.get("png", "") for f in self.s.get("figures", []))
        return (_table(["file", "content"], [[f"<code>{escape(a)}</code>", escape(b)] for a, b in items])
                + "<p>Figures: " + ", ".join(f"<code>{escape(x)}</code>" for x in names if x) + "</p>")


def _plain(html: str) -> str:
    """The text of an HTML fragment (tags dropped, entities read)."""
    from html import unescape

    return unescape(re.sub(r"<[^>]+>", "", html)).strip()


def answer_text(summary: dict) -> str:
    """The report's first screen as terminal lines (``run``'s closing summary): the same blocks, in display units."""
    page = _Page(summary, Path("."))
    blocks = page.answer_blocks()
    lines = [_plain(page._verdict()), _plain(blocks[0][2][0][0])]
    for title, headers, rows, more in blocks[1:]:
        lines.append(f"{title}:")
        if headers:
            cells = [[_plain(c) for c in row] for row in rows]
            widths = [max(len(h), *(len(r[i]) for r in cells if i < len(r))) for i, h in enumerate(headers)]
            lines.append("  " + "  ".join(h.ljust(w) for h, w in zip(headers, widths)).rstrip())
            lines += ["  " + "  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in cells]
        else:
            lines += [f"  {_plain(row[0])}" for row in rows]
        if more:
            lines.append(f"  ({_plain(more)} in the report)")
    return "\n".join(lines)


def render(summary: dict, out_dir: Path) -> str:
    """The whole page as a string; figures are read from ``out_dir`` (SVG inlined)."""
    page = _Page(summary, Path(out_dir))
    p = summary["problem"]
    # The worksheet's slips bear on its own car only: another car's page has no such section (summary.json: slips = []).
    sections = [(sid, title) for sid, title in SECTIONS if sid != "slips" or summary.get("slips")]
    body = [f"<h1>maglev-opt: {escape(p['name'])}</h1><p>{escape(p.get('title') or '')}</p>",
            "<nav>" + " | ".join(f'<a href="#{sid}">{escape(title)}</a>' for sid, title in sections) + "</nav>"]
    for sid, title in sections:
        body.append(f'<section id="{sid}"><h2>{escape(title)}</h2>{getattr(page, sid)()}</section>')
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>maglev-opt report: {escape(p['name'])}</title><style>{STYLE}</style></head><body>"
            + "\n".join(body) + "</body></html>\n")


def write_report(result: RunResult, out_dir: Path) -> Path:
    """Write ``out_dir``/report.html for a run's typed result."""
    import json

    # Render from the JSON round trip of its one rendering, so that the page shows exactly what summary.json
    # holds (NaN and inf as n/a) and every number on it can be looked up there by its path.
    data = json.loads(json.dumps(finite(result.to_dict())))
    path = Path(out_dir) / "report.html"
    path.write_text(render(data, out_dir), encoding="utf-8")
    return path


__all__ = ["SECTIONS", "Numbers", "answer_text", "render", "write_report"]
