"""Human-readable numbers and tables in the problem's display units (machine outputs stay SI); every layer's text uses them."""

from __future__ import annotations

from .units import AMPERE_TURNS, CURRENT_GAIN, FORCE, LENGTH, MASS, STIFFNESS, from_si


class Display:
    """Converts SI numbers to the problem's display units, with the unit in the label."""

    def __init__(self, display):
        self.units = display

    def length(self, v: float) -> str:
        return f"{from_si(v, LENGTH, self.units.length):.6g} {self.units.length}"

    def force(self, v: float) -> str:
        return f"{from_si(v, FORCE, self.units.force):.6g} {self.units.force}"

    def ampere_turns(self, v: float) -> str:
        return f"{from_si(v, AMPERE_TURNS, self.units.ampere_turns):.6g} {self.units.ampere_turns}"

    def stiffness(self, v: float) -> str:
        unit = f"{self.units.force}/{self.units.gain_length}"
        return f"{from_si(v, STIFFNESS, unit):.7g} {unit}"

    def current_gain(self, v: float) -> str:
        unit = f"{self.units.force}/{self.units.ampere_turns}"
        return f"{from_si(v, CURRENT_GAIN, unit):.7g} {unit}"

    def mass(self, v: float) -> str:
        return f"{from_si(v, MASS, self.units.mass):.6g} {self.units.mass}"

    def kf(self, v: float) -> str:
        """Kf [A/m] as ampere-turn unit per length unit (e.g. kA_turn/ft for the worksheet's 2463.2)."""
        per = from_si(1.0, LENGTH, self.units.gain_length)  # length units per metre
        return f"{from_si(v, AMPERE_TURNS, self.units.ampere_turns) / per:.6g} {self.units.ampere_turns}/{self.units.gain_length}"


def table(rows: list[tuple[str, str]], title: str = "") -> str:
    width = max((len(k) for k, _ in rows), default=0)
    lines = [title, "-" * len(title)] if title else []
    lines += [f"  {k:<{width}}  {v}" for k, v in rows]
    return "\n".join(lines)


def scenario_rows(metrics: dict, show: Display) -> list[tuple[str, str]]:
    rows = []
    for name, m in metrics.items():
        text = (f"peak gap error {show.length(m['peak_gap_error'])} at {m['peak_gap_error_time']:.4g} s; "
                f"peak coil {show.ampere_turns(m['peak_coil_current'])} at {m['peak_coil_current_time']:.4g} s")
        if "gap_error_at_end_of_descent" in m:
            text += f"; gap error at end of descent {show.length(abs(m['gap_error_at_end_of_descent']))}"
        rows.append((name, text))
    return rows


#: How a value in an SI unit is shown to a person: (display kind, significant digits or None for the
#: display unit's own). The kind names a Display method or a fixed unit; the limit's unit decides, never its name.
DISPLAY_KIND = {"m": ("length", None), "A": ("ampere_turns", None), "kg": ("mass", None), "N": ("force", None),
                "N/m": ("stiffness", None), "N/A": ("current_gain", None), "rad": ("deg", 4), "s": ("ms", 4), "A/m": ("kf", None),
                "1/s": ("1/s", 5), "rad/s": ("rad/s", 5), "s^2": ("s^2", 5), "1": ("1", 5),
                "A/s": ("ampere_turns/s", None)}


def display_kind(unit: str) -> tuple[str, int | None]:
    """(display kind, digits) of an SI unit; an unknown unit is shown as itself."""
    return DISPLAY_KIND.get(unit, (unit, 5))


def limit_value(value: float | None, unit: str, show: Display) -> str:
    """A value in SI ``unit`` (a Limit's value, bound or NLP value) in the problem's display units."""
    import math

    if value is None or not math.isfinite(value):
        return "n/a" if value is None else f"{value}"
    kind, digits = display_kind(unit)
    if kind in ("length", "ampere_turns", "kf", "mass", "force", "stiffness", "current_gain"):
        return getattr(show, kind)(value)
    if kind == "ampere_turns/s":
        return show.ampere_turns(value) + "/s"
    if kind == "deg":
        return f"{math.degrees(value):.{digits}g} deg"
    if kind == "ms":
        return f"{1e3 * value:.{digits}g} ms"
    return f"{value:.{digits}g}" + ("" if kind == "1" else f" {kind}")


def told_apart(value: float, bound: float) -> tuple[str, str]:
    """Value and bound with the fewest significant digits (at least 4) that show they differ: a violation by
    0.003 % must not read "0.00127 (bound 0.00127)"."""
    a = b = ""
    for digits in range(4, 18):  # 17 significant digits tell any two doubles apart
        a, b = f"{value:.{digits}g}", f"{bound:.{digits}g}"
        if a != b or value == bound:
            break
    return a, b


def limit_pair(value: float, bound: float, unit: str, show: Display) -> tuple[str, str]:
    """A limit's value and bound in the problem's display units, each with its unit, at the fewest significant digits
    (at least 4) that tell them apart: a violation by 0.003 % must not read "0.00127 in (bound 0.00127 in)"."""
    import math

    if not (math.isfinite(value) and math.isfinite(bound)):
        return limit_value(value, unit, show), limit_value(bound, unit, show)
    kind, _ = display_kind(unit)
    u = show.units
    exact = {"length": (LENGTH, u.length), "force": (FORCE, u.force), "ampere_turns": (AMPERE_TURNS, u.ampere_turns),
             "ampere_turns/s": (AMPERE_TURNS, u.ampere_turns), "mass": (MASS, u.mass)}
    if kind in exact:
        dim, name = exact[kind]
        scale, label = from_si(1.0, dim, name), name + ("/s" if kind == "ampere_turns/s" else "")
    elif kind in ("deg", "ms"):
        scale, label = (180.0 / math.pi, "deg") if kind == "deg" else (1e3, "ms")
    elif kind in ("stiffness", "current_gain", "kf"):  # composite display units: the formatter's own digits
        return limit_value(value, unit, show), limit_value(bound, unit, show)
    else:
        scale, label = 1.0, "" if kind == "1" else kind
    suffix = f" {label}" if label else ""
    a, b = told_apart(value * scale, bound * scale)
    return a + suffix, b + suffix
