"""Figures in the problem's display units: pole-zero map (worksheet Fig. 3), responses (Fig. 6A/6B), Bode, Nyquist.

What an engineer reads, not the data's whole range: the pole-zero map shows the dominant poles (the far ones listed),
the Bode phase is unwrapped and drawn around the crossover, the inputs start from rest so a step shows as a step.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no screen on build machines; figures go to files
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MultipleLocator  # noqa: E402

from ..units import AMPERE_TURNS, FORCE, LENGTH, MASS, STIFFNESS, from_si  # noqa: E402

#: A signal whose peak is below this fraction of the largest signal it is drawn with is zero to rounding. The
#: exact responses carry relative rounding of 1e-16 to 1e-12 (matrix exponentials of a 64-state loop, thousands
#: of steps); a plotted line resolves 1e-3 of its axis. 1e-9 lies three decades above the one and six below the
#: other: nothing below it is physics a figure could show.
ZERO_TO_ROUNDING = 1e-9


def save(fig, out_dir: Path, stem: str) -> list[str]:
    """Write ``stem``.png and ``stem``.svg; returns the file names."""
    out_dir.mkdir(parents=True, exist_ok=True)
    names = []
    for ext in ("png", "svg"):
        path = out_dir / f"{stem}.{ext}"
        fig.savefig(path, dpi=120, bbox_inches="tight")
        names.append(path.name)
    plt.close(fig)
    return names


def display_unit(si_unit: str, display) -> tuple[str, float]:
    """(display unit, factor: display value = factor * SI value) of a value in ``si_unit``, by the problem's
    ``[display]`` units (``display``: a :class:`~maglev_opt.problem.DisplayUnits`); SI itself where none applies.

    Every unit here is a plain multiple of its SI unit (no offsets), so one factor converts a whole array.
    """
    per_length = from_si(1.0, LENGTH, display.gain_length)
    linear = {"m": (display.length, lambda: from_si(1.0, LENGTH, display.length)),
              "A": (display.ampere_turns, lambda: from_si(1.0, AMPERE_TURNS, display.ampere_turns)),
              "N": (display.force, lambda: from_si(1.0, FORCE, display.force)),
              "kg": (display.mass, lambda: from_si(1.0, MASS, display.mass)),
              "N/m": (f"{display.force}/{display.gain_length}",
                      lambda: from_si(1.0, STIFFNESS, f"{display.force}/{display.gain_length}")),
              "N/A": (f"{display.force}/{display.ampere_turns}",
                      lambda: from_si(1.0, FORCE, display.force) / from_si(1.0, AMPERE_TURNS, display.ampere_turns)),
              "A/m": (f"{display.ampere_turns}/{display.gain_length}",
                      lambda: from_si(1.0, AMPERE_TURNS, display.ampere_turns) / per_length),
              "m^2 s": (f"{display.length}^2 s", lambda: from_si(1.0, LENGTH, display.length) ** 2),
              "rad": ("deg", lambda: float(np.degrees(1.0)))}
    if si_unit in linear:
        unit, factor = linear[si_unit]
        return unit, factor()
    return si_unit, 1.0


def sig3(v: float) -> str:
    """``v`` to three significant digits, without an exponent where it is not needed (-4441.7 -> -4440)."""
    return f"{float(f'{v:.3g}'):g}"


def _roots(values: np.ndarray) -> list[str]:
    """Each root rounded, a conjugate pair as one "a ± bj"."""
    out = []
    for v in sorted(values, key=lambda v: (abs(v), v.real, -v.imag)):
        if v.imag < 0 and np.any(np.isclose(values, np.conj(v))):
            continue  # its conjugate stands for both
        out.append(sig3(v.real) + (f" ± {sig3(abs(v.imag))}j" if v.imag else ""))
    return out


def pole_zero_map(open_loop_poles, closed_loop_poles, controller_zeros, title: str, *, scale: float | None = None,
                  scale_name: str = "the slowest closed-loop pole", factor: float = 10.0):
    """Open-loop poles, the controller's zeros and the closed-loop poles in the s-plane: the dominant ones.

    The axes show every pole and zero within ``factor`` times ``scale`` [rad/s] of the origin (``scale_name`` says
    what ``scale`` is; default the slowest closed-loop pole's |s|). The classic rule: a pole ten times farther
    out than the dominant ones changes the response by a few per cent. The far ones (coil, sensor and the delay's
    Pade poles, at thousands of rad/s) are listed by value in a text box below the axes instead of squeezing the
    dominant poles into a dot at the origin.
    """
    fig, ax = plt.subplots(figsize=(6, 4.5))
    groups = [("open-loop poles", np.asarray(open_loop_poles, dtype=complex).ravel(), dict(marker="x", s=80, color="tab:red")),
              ("closed-loop poles", np.asarray(closed_loop_poles, dtype=complex).ravel(), dict(marker="x", s=80, color="tab:blue")),
              ("controller zeros", np.asarray(controller_zeros, dtype=complex).ravel(),
               dict(marker="o", s=70, facecolors="none", edgecolors="tab:green"))]
    every = np.concatenate([g[1] for g in groups])
    if scale is None:
        cl = np.abs(groups[1][1]) if groups[1][1].size else np.abs(every)
        off_origin = cl[cl > 1e-9 * cl.max()] if cl.size and cl.max() > 0 else cl
        scale = float(off_origin.min()) if off_origin.size else 0.0
    if not scale > 0:  # every pole at the origin: the view is set by the farthest point, nothing is left out
        scale = float(np.abs(every).max(initial=0.0)) / factor or 1.0
    radius = factor * scale
    shown, far = [], []
    for label, values, style in groups:
        near = values[np.abs(values) <= radius]
        ax.scatter(near.real, near.imag, label=label, **style)
        shown.append(near)
        if values.size > near.size:
            rest = values[np.abs(values) > radius]
            far.append(f"{label} ({rest.size}): " + ", ".join(_roots(rest)))
    near = np.concatenate(shown)
    lo, hi = min(near.real.min(initial=0.0), 0.0), max(near.real.max(initial=0.0), 0.0)
    span = hi - lo if hi > lo else radius
    ax.set_xlim(lo - 0.12 * span, hi + 0.12 * span)
    top = np.abs(near.imag).max(initial=0.0)
    top = top if top > 0.05 * span else 0.5 * span
    ax.set_ylim(-1.15 * top, 1.15 * top)
    ax.axvline(0, color="k", lw=0.8)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xlabel("Re s [rad/s]")
    ax.set_ylabel("Im s [rad/s]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if far:
        ax.text(0.0, -0.16, f"not shown: |s| > {sig3(radius)} rad/s ({factor:g} x {scale_name}, {sig3(scale)} rad/s); "
                "values in rad/s\n" + "\n".join(far), transform=ax.transAxes, va="top", ha="left", fontsize=7,
                bbox=dict(boxstyle="round", facecolor="white", edgecolor="0.6"))
    return fig


def _with_rest(t: np.ndarray, values: np.ndarray, rest: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The signal with the loop at rest before it starts: ``rest`` over a twentieth of its span before t[0], so that a
    step at t[0] is seen as a step (the scenarios are deviations from the equilibrium, zero before they begin)."""
    before = t[0] - 0.05 * (t[-1] - t[0])
    return np.concatenate([[before, t[0]], t]), np.concatenate([[rest, rest], values])


def scenario_responses(responses: dict, length_unit: str, title: str, *, force_unit: str = "N"):
    """Fig. 6A (guideway input) and 6B (gap error) for the gust and the descent, in the display units.

    Each input is drawn from its pre-step value 0 (the loop at rest before t = 0), so the gust's step shows as a step
    from 0 and not as a flat line on an axis around its value.
    """
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex="col")
    for col, name in enumerate(("gust", "descent")):
        r = responses.get(name)
        if r is None:
            continue
        t = np.asarray(r.t)
        inputs = np.array([r.scenario.input_at(x) for x in t])
        if name == "gust":
            axes[0, col].plot(*_with_rest(t, inputs[:, 0] * from_si(1.0, FORCE, force_unit)), color="tab:gray")
            axes[0, col].set_ylabel(f"gust force Fd [{force_unit}]")
        else:
            axes[0, col].plot(*_with_rest(t, inputs[:, 1] * from_si(1.0, LENGTH, length_unit)), color="tab:gray")
            axes[0, col].set_ylabel(f"guideway g [{length_unit}]")
        axes[0, col].set_title(f"Fig. 6A: {name} input (from rest at t < 0)")
        gap = np.asarray(r.output("gap_error")) * from_si(1.0, LENGTH, length_unit)
        axes[1, col].plot(*_with_rest(t, gap), color="tab:blue")
        axes[1, col].set_ylabel(f"gap error [{length_unit}]")
        axes[1, col].set_xlabel("time [s]")
        axes[1, col].set_title(f"Fig. 6B: {name} response")
        for ax in axes[:, col]:
            ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


#: Line colour of each design in every comparison figure, so a design looks the same throughout a report.
DESIGN_COLORS = {"analytic": "tab:blue", "tuned": "tab:orange"}


def _color(label: str) -> str:
    return DESIGN_COLORS.get(label, "tab:gray")


def _phase_window(w: np.ndarray, r: dict, window: tuple[float, float]) -> tuple[float, float]:
    """The frequencies [rad/s] the phase of one loop is read at: from ``window[0]`` times below its gain crossovers to
    ``window[1]`` times above, widened to the phase crossovers next to them (x 1.5: where the lower and upper gain
    margins are read). The whole grid where the loop has no gain crossover. A delay's phase -wT runs away above the
    crossover, so the window comes from the crossover, never from the data's range."""
    gains = [x for x in (r.get("gain_crossovers") or [r.get("crossover_frequency")]) if x is not None and np.isfinite(x) and x > 0]
    if not gains:
        return float(w.min()), float(w.max())
    lo, hi = min(gains) / window[0], max(gains) * window[1]
    phases = [x for x in (r.get("phase_crossovers") or []) if x is not None and np.isfinite(x) and x > 0]
    below, above = [x for x in phases if x < min(gains)], [x for x in phases if x > max(gains)]
    if below:
        lo = min(lo, max(below) / 1.5)
    if above:
        hi = max(hi, min(above) * 1.5)
    return max(lo, float(w.min())), min(hi, float(w.max()))


def bode(curves: list[dict], title: str, *, window: tuple[float, float] = (10.0, 3.0)):
    """|L|, phase of L and |S| = |1/(1+L)| against frequency, with the crossovers, margins and Ms marked.

    Each curve is a dict with ``label``, ``omega`` [rad/s], ``L`` (complex L(jw)) and
    ``robustness`` (the exact figures of that loop: Ms, crossover_frequency, phase_margin ...), and
    optionally ``S`` (S(jw) from the sensitivity's own state space; else 1/(1 + L)).

    The phase is unwrapped and drawn only from a decade below each loop's gain crossover to three times above it
    (``window``; widened to the phase crossovers next to it, see :func:`_phase_window`): what the margins are read
    from. Below the crossover the phase stays bounded; above it a delay's -wT runs away (-6000 deg at 1e5 rad/s for
    the worksheet's 1 ms), and at ten times the crossover it already spans 800 deg, flattening the margins to nothing.
    """
    fig, axes = plt.subplots(3, 1, figsize=(8, 8.5), sharex=True)
    shown = []
    windows = []
    for i, c in enumerate(curves):
        w, L, r, color = np.asarray(c["omega"]), np.asarray(c["L"]), c["robustness"], _color(c["label"])
        axes[0].semilogx(w, 20 * np.log10(np.abs(L)), color=color, label=c["label"])
        phase = np.degrees(np.unwrap(np.angle(L)))
        # The unwrapped phase is defined up to 360 deg: shift it so that the phase at the gain crossover
        # (else at the highest frequency) lies in (-360, 0], where the -180 line reads the phase margin.
        wc = r.get("crossover_frequency")
        has_wc = wc is not None and np.isfinite(wc)
        at = np.interp(np.log(wc), np.log(w), phase) if has_wc else phase[-1]
        phase -= 360.0 * np.ceil(at / 360.0)
        lo, hi = _phase_window(w, r, window)
        windows.append((lo, hi))
        inside = (w >= lo) & (w <= hi)
        axes[1].semilogx(w, np.where(inside, phase, np.nan), color=color)
        shown.append(phase[inside])
        S = np.asarray(c["S"]) if "S" in c else 1.0 / (1.0 + L)
        axes[2].semilogx(w, 20 * np.log10(np.abs(S)), color=color)
        if has_wc:
            for ax in axes[:2]:
                ax.axvline(wc, color=color, ls=":", lw=1)
            # The phase margin as a bar from -180 deg up to the phase at the crossover.
            axes[1].plot([wc, wc], [-180.0, np.interp(np.log(wc), np.log(w), phase)], color=color, lw=2.5, alpha=0.6)
            # One label line per design, stacked, so that close crossovers do not overprint each other.
            axes[0].annotate(f"PM {np.degrees(r['phase_margin']):.3g} deg at {wc:.4g} rad/s", (wc, 0), xytext=(6, 6 + 11 * i),
                             textcoords="offset points", fontsize=7, color=color)
        if r.get("Ms") is not None:
            axes[2].axhline(20 * np.log10(r["Ms"]), color=color, ls="--", lw=1, label=f"{c['label']}: Ms {r['Ms']:.3g}")
    axes[0].axhline(0, color="k", lw=0.8)
    axes[1].axhline(-180, color="k", lw=0.8)
    values = np.concatenate(shown) if shown else np.array([])
    values = values[np.isfinite(values)]
    if values.size:
        # The phase read, and the -180 line the margins are read from, with a 45-degree border.
        top, bottom = max(values.max(), -180.0), min(values.min(), -180.0)
        axes[1].set_ylim(45.0 * np.floor(bottom / 45.0 - 0.25), 45.0 * np.ceil(top / 45.0 + 0.25))
        span = np.diff(axes[1].get_ylim())[0]
        axes[1].yaxis.set_major_locator(MultipleLocator(45.0 if span <= 360 else 90.0 if span <= 900 else 180.0))
        lo, hi = min(x for x, _ in windows), max(x for _, x in windows)
        axes[1].text(0.01, 0.03, f"phase drawn from {lo:.3g} to {hi:.3g} rad/s: {window[0]:g} x below to {window[1]:g} x above "
                     "the gain crossover, and the phase crossovers next to it", transform=axes[1].transAxes, fontsize=7, color="0.3")
    axes[0].set_ylabel("|L| [dB]")
    axes[1].set_ylabel("phase of L [deg]")
    axes[2].set_ylabel("|S| [dB]")
    axes[2].set_xlabel("frequency [rad/s]")
    axes[0].set_title(title)
    axes[0].legend(loc="best", fontsize=8)
    axes[2].legend(loc="best", fontsize=8)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    return fig


def nyquist(curves: list[dict], title: str, *, radius: float = 3.0):
    """L(jw) near -1, with the Ms circle |1 + L| = 1/Ms of each design and the unit circle (phase margin).

    The loop has an integrator, so |L| grows without bound at low frequency; the view is
    limited to ``radius`` around the origin, where the margins are read.
    """
    fig, ax = plt.subplots(figsize=(6.5, 6))
    t = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(t), np.sin(t), color="k", lw=0.6, ls=":", label="unit circle")
    for c in curves:
        L, r, color = np.asarray(c["L"]), c["robustness"], _color(c["label"])
        ax.plot(L.real, L.imag, color=color, label=f"{c['label']}: L(jw), w > 0")
        ax.plot(L.real, -L.imag, color=color, lw=0.8, ls="--", alpha=0.6)
        if r.get("Ms"):
            rho = 1.0 / r["Ms"]
            ax.plot(-1 + rho * np.cos(t), rho * np.sin(t), color=color, lw=1.2, ls="-.",
                    label=f"{c['label']}: |1 + L| = 1/Ms ({r['Ms']:.3g})")
        upper = r.get("gain_margin_upper")
        if upper is not None and np.isfinite(upper) and upper > 1:
            ax.plot([-1.0 / upper], [0.0], marker="|", ms=14, color=color)
    ax.plot([-1], [0], marker="+", ms=12, mew=2, color="tab:red", label="-1")
    ax.set_xlim(-radius, radius)
    ax.set_ylim(-radius, radius)
    ax.set_aspect("equal")
    for axis_line in (ax.axhline, ax.axvline):
        axis_line(0, color="k", lw=0.5)
    ax.set(xlabel="Re L(jw)", ylabel="Im L(jw)", title=title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=7)
    return fig


def design_comparison(responses: dict, length_unit: str, ampere_turns_unit: str, coil_limit: float, title: str):
    """Gap error and coil ampere-turns of each design (``responses``: label -> scenario -> Response), every scenario."""
    from ..units import AMPERE_TURNS

    names = [n for n in ("gust", "descent", "step", "combined") if any(n in r for r in responses.values())]
    fig, axes = plt.subplots(2, max(len(names), 1), figsize=(3.4 * max(len(names), 1), 6), squeeze=False)
    # One factor per unit (every one here is a plain multiple of SI): pint per sample cost seconds per figure.
    per_metre, per_ampere_turn = from_si(1.0, LENGTH, length_unit), from_si(1.0, AMPERE_TURNS, ampere_turns_unit)
    limit = coil_limit * per_ampere_turn
    for col, name in enumerate(names):
        peak = 0.0
        for label, by_scenario in responses.items():
            r = by_scenario.get(name)
            if r is None:
                continue
            gap = per_metre * np.asarray(r.output("gap_error"), dtype=float)
            coil = per_ampere_turn * np.asarray(r.output("coil_ampere_turns"), dtype=float)
            axes[0, col].plot(r.t, gap, color=_color(label), label=label)
            axes[1, col].plot(r.t, coil, color=_color(label), label=label)
            peak = max(peak, float(np.abs(coil).max()))
        # The limit is drawn only where a response comes near it: far away it would flatten the curves.
        if peak > 0.5 * limit:
            for sign in (1, -1):
                axes[1, col].axhline(sign * limit, color="tab:red", ls="--", lw=0.8, label="coil limit" if sign > 0 else None)
            axes[1, col].legend(loc="best", fontsize=7)
        axes[0, col].set_title(name)
        axes[0, col].set_ylabel(f"gap error [{length_unit}]")
        axes[1, col].set_ylabel(f"coil [{ampere_turns_unit}]")
        axes[1, col].set_xlabel("time [s]")
        for ax in axes[:, col]:
            ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def response_axes(count: int, *, width: float = 7.0, height: float = 2.6):
    """A new figure of ``count`` Axes stacked on one time axis (the library's Response.plot and mo.compare draw into them)."""
    fig, axes = plt.subplots(count, 1, figsize=(width, height * count), sharex=True, squeeze=False)
    return fig, axes[:, 0]
