"""Figures of the digital controller: margins and coil peak against the sample rate, the anti-windup step, the z-plane."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..units import AMPERE_TURNS, LENGTH, from_si
from .figures import plt, save


def sample_rate_sweep(sweep: dict, bounds: dict, coil_limit: float, ampere_turns_unit: str, title: str):
    """Ms, phase and delay margins and the step's unsaturated coil peak against the sample rate, with the limits."""
    rows = [r for r in sweep["rows"] if r["stable"]]
    fs = np.array([r["sample_rate_hz"] for r in rows]) / 1e3
    fig, axes = plt.subplots(2, 2, figsize=(9, 6), sharex=True)
    series = [("Ms", [r["Ms"] for r in rows], bounds.get("max_sensitivity")),
              ("phase margin [deg]", [math.degrees(r["phase_margin"]) for r in rows], bounds.get("phase_margin") and math.degrees(bounds["phase_margin"])),
              ("delay margin [ms]", [1e3 * r["delay_margin"] for r in rows], bounds.get("delay_margin") and 1e3 * bounds["delay_margin"]),
              (f"step coil peak, unsaturated [{ampere_turns_unit}]", [from_si(r["peak_coil_step"], AMPERE_TURNS, ampere_turns_unit) for r in rows],
               from_si(coil_limit, AMPERE_TURNS, ampere_turns_unit))]
    for ax, (label, values, bound) in zip(axes.flat, series):
        ax.plot(fs, values, "o-", color="tab:blue")
        if bound:
            ax.axhline(bound, color="tab:red", ls="--", lw=1, label="limit")
            ax.legend(fontsize=8)
        lowest = sweep.get("lowest_rate_meeting_limits_nominal_hz")
        if lowest:
            ax.axvline(lowest / 1e3, color="tab:green", ls=":", lw=1)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("sample rate [kHz]")
    every, nominal = sweep.get("lowest_rate_meeting_limits_hz"), sweep.get("lowest_rate_meeting_limits_nominal_hz")
    fig.suptitle(title + "; nominal plant (dotted green: lowest rate meeting every limit)\n"
                 + (f"every limit at every model met from {every / 1e3:g} kHz" if every else "no rate meets every limit at every model")
                 + "; " + (f"nominal plant from {nominal / 1e3:g} kHz" if nominal else "none for the nominal plant"), fontsize=10)
    fig.tight_layout()
    return fig


def anti_windup_step(runs: dict, coil_limit: float, length_unit: str, ampere_turns_unit: str, title: str, window: float = 0.15):
    """Gap error, coil command and superconducting ampere-turns over the first ``window`` seconds of the step:
    back-calculation, plain integration, and the law without saturation."""
    fig, (top, mid, bottom) = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    styles = {"anti_windup": ("tab:blue", "-"), "no_anti_windup": ("tab:red", "--"), "unsaturated": ("0.5", ":")}
    per_metre, per_ampere_turn = from_si(1.0, LENGTH, length_unit), from_si(1.0, AMPERE_TURNS, ampere_turns_unit)  # one factor each
    for name, run in runs.items():
        color, ls = styles.get(name, ("k", "-"))
        t = np.asarray(run["t"])
        keep = t <= window
        ms = 1e3 * t[keep]
        top.plot(ms, per_metre * np.asarray(run["gap_error"])[keep], color=color, ls=ls, label=name.replace("_", " "))
        mid.plot(ms, per_ampere_turn * np.asarray(run["coil_command"])[keep], color=color, ls=ls)
        bottom.plot(ms, per_ampere_turn * np.asarray(run["sc_current"])[keep], color=color, ls=ls)
    for sign in (1, -1):
        mid.axhline(sign * coil_limit * per_ampere_turn, color="k", lw=0.8)
    top.set_ylabel(f"gap error [{length_unit}]")
    mid.set_ylabel(f"coil command [{ampere_turns_unit}]")
    bottom.set_ylabel(f"superconducting [{ampere_turns_unit}]")
    bottom.set_xlabel(f"t [ms] (first {1e3 * window:g} ms)")
    top.legend(fontsize=8)
    for ax in (top, mid, bottom):
        ax.grid(True, alpha=0.3)
    top.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def z_plane(eigenvalues: list[dict], title: str):
    """The discrete closed loop's eigenvalues with the unit circle."""
    fig, ax = plt.subplots(figsize=(5, 5))
    theta = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(theta), np.sin(theta), color="0.5", lw=0.8)
    ax.plot([e["re"] for e in eigenvalues], [e["im"] for e in eigenvalues], "x", color="tab:blue")
    ax.set_aspect("equal")
    ax.set_xlabel("Re z")
    ax.set_ylabel("Im z")
    ax.grid(True, alpha=0.3)
    ax.set_title(title, fontsize=10)
    return fig


def export_figures(out_dir: Path, problem, result) -> list[str]:
    """Write the export's figures (PNG and SVG) into ``out_dir``; returns the file names."""
    d = problem.display
    names = []
    if result.sweep:
        c = problem.section("constraints")
        bounds = {"max_sensitivity": c.max_sensitivity, "phase_margin": c.phase_margin, "delay_margin": c.delay_margin}
        names += save(sample_rate_sweep(result.sweep, bounds, problem.limits.coil_ampere_turns, d.ampere_turns,
                                        f"{problem.name}, {result.design} design"), out_dir, "sample_rate_sweep")
    if result.anti_windup:
        names += save(anti_windup_step(result.anti_windup["runs"], problem.limits.coil_ampere_turns, d.length, d.ampere_turns,
                                       f"{result.anti_windup.get('scenario', {}).get('name', 'step')} at {result.sample_rate_hz:g} Hz, coil saturating, "
                                       f"{result.anti_windup['plant']}"),
                      out_dir, "anti_windup_step")
    if result.eigenvalues:
        names += save(z_plane(result.eigenvalues, f"discrete closed loop, max |z| = {result.spectral_radius:.6f}"), out_dir, "z_plane")
    return names
