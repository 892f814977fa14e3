"""Figures in the problem's display units: pole-zero map (worksheet Fig. 3) and responses (Fig. 6A/6B)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no screen on build machines; figures go to files
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..units import LENGTH, from_si  # noqa: E402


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


def pole_zero_map(open_loop_poles, closed_loop_poles, controller_zeros, title: str):
    """Open-loop poles, the controller's zeros and the closed-loop poles in the s-plane."""
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ol = np.asarray(open_loop_poles)
    cl = np.asarray(closed_loop_poles)
    z = np.asarray(controller_zeros)
    ax.scatter(ol.real, ol.imag, marker="x", s=80, color="tab:red", label="open-loop poles")
    ax.scatter(cl.real, cl.imag, marker="x", s=80, color="tab:blue", label="closed-loop poles")
    ax.scatter(z.real, z.imag, marker="o", s=70, facecolors="none", edgecolors="tab:green", label="controller zeros")
    ax.axvline(0, color="k", lw=0.8)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xlabel("Re s [rad/s]")
    ax.set_ylabel("Im s [rad/s]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def scenario_responses(responses: dict, length_unit: str, title: str):
    """Fig. 6A (guideway input) and 6B (gap error) for the gust and the descent."""
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex="col")
    for col, name in enumerate(("gust", "descent")):
        r = responses.get(name)
        if r is None:
            continue
        inputs = np.array([r.scenario.input_at(t) for t in r.t])
        if name == "gust":
            axes[0, col].plot(r.t, inputs[:, 0] / 1000.0, color="tab:gray")
            axes[0, col].set_ylabel("gust force Fd [kN]")
        else:
            axes[0, col].plot(r.t, [from_si(v, LENGTH, length_unit) for v in inputs[:, 1]], color="tab:gray")
            axes[0, col].set_ylabel(f"guideway g [{length_unit}]")
        axes[0, col].set_title(f"Fig. 6A: {name} input")
        gap = np.array([from_si(v, LENGTH, length_unit) for v in r.output("gap_error")])
        axes[1, col].plot(r.t, gap, color="tab:blue")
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


def bode(curves: list[dict], title: str):
    """|L|, phase of L and |S| = |1/(1+L)| against frequency, with the crossovers, margins and Ms marked.

    Each curve is a dict with ``label``, ``omega`` [rad/s], ``L`` (complex L(jw)) and
    ``robustness`` (the exact figures of that loop: Ms, crossover_frequency, phase_margin ...), and
    optionally ``S`` (S(jw) from the sensitivity's own state space; else 1/(1 + L)).
    """
    fig, axes = plt.subplots(3, 1, figsize=(8, 8.5), sharex=True)
    for i, c in enumerate(curves):
        w, L, r, color = np.asarray(c["omega"]), np.asarray(c["L"]), c["robustness"], _color(c["label"])
        axes[0].semilogx(w, 20 * np.log10(np.abs(L)), color=color, label=c["label"])
        phase = np.degrees(np.unwrap(np.angle(L)))
        # The unwrapped phase is defined up to 360 deg: shift it so that the phase at the gain crossover
        # (else at the highest frequency) lies in (-360, 0], where the -180 line reads the phase margin.
        wc = r.get("crossover_frequency")
        at = np.interp(np.log(wc), np.log(w), phase) if wc is not None and np.isfinite(wc) else phase[-1]
        phase -= 360.0 * np.ceil(at / 360.0)
        axes[1].semilogx(w, phase, color=color)
        S = np.asarray(c["S"]) if "S" in c else 1.0 / (1.0 + L)
        axes[2].semilogx(w, 20 * np.log10(np.abs(S)), color=color)
        if wc is not None and np.isfinite(wc):
            for ax in axes[:2]:
                ax.axvline(wc, color=color, ls=":", lw=1)
            # One label line per design, stacked, so that close crossovers do not overprint each other.
            axes[0].annotate(f"PM {np.degrees(r['phase_margin']):.3g} deg at {wc:.4g} rad/s", (wc, 0), xytext=(6, 6 + 11 * i),
                             textcoords="offset points", fontsize=7, color=color)
        if r.get("Ms") is not None:
            axes[2].axhline(20 * np.log10(r["Ms"]), color=color, ls="--", lw=1, label=f"{c['label']}: Ms {r['Ms']:.3g}")
    axes[0].axhline(0, color="k", lw=0.8)
    axes[1].axhline(-180, color="k", lw=0.8)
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
    limit = from_si(coil_limit, AMPERE_TURNS, ampere_turns_unit)
    for col, name in enumerate(names):
        peak = 0.0
        for label, by_scenario in responses.items():
            r = by_scenario.get(name)
            if r is None:
                continue
            gap = [from_si(v, LENGTH, length_unit) for v in r.output("gap_error")]
            coil = [from_si(v, AMPERE_TURNS, ampere_turns_unit) for v in r.output("coil_ampere_turns")]
            axes[0, col].plot(r.t, gap, color=_color(label), label=label)
            axes[1, col].plot(r.t, coil, color=_color(label), label=label)
            peak = max(peak, max(abs(v) for v in coil))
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
