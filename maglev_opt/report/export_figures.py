"""Figures of the digital controller: margins and coil peak against the sample rate, the anti-windup step, the z-plane."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..analysis.limits import magnet_limits
from ..units import AMPERE_TURNS, LENGTH, from_si
from .figures import plt, save


def sample_rate_sweep(sweep: dict, bounds: dict, coil_limit: float, ampere_turns_unit: str, title: str, coil_label: str = "coil"):
    """Ms, phase and delay margins and the step's unsaturated coil peak (``coil_label``: a normal-conducting magnet's current
    swing) against the sample rate, with the limits."""
    rows = [r for r in sweep["rows"] if r["stable"]]
    fs = np.array([r["sample_rate_hz"] for r in rows]) / 1e3
    fig, axes = plt.subplots(2, 2, figsize=(9, 6), sharex=True)
    series = [("Ms", [r["Ms"] for r in rows], bounds.get("max_sensitivity")),
              ("phase margin [deg]", [math.degrees(r["phase_margin"]) for r in rows], bounds.get("phase_margin") and math.degrees(bounds["phase_margin"])),
              ("delay margin [ms]", [1e3 * r["delay_margin"] for r in rows], bounds.get("delay_margin") and 1e3 * bounds["delay_margin"]),
              (f"step {coil_label} peak, unsaturated [{ampere_turns_unit}]",
               [from_si(r["peak_coil_step"], AMPERE_TURNS, ampere_turns_unit) for r in rows], from_si(coil_limit, AMPERE_TURNS, ampere_turns_unit))]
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


def anti_windup_step(runs: dict, series: list[tuple], length_unit: str, title: str, window: float = 0.15):
    """Gap error and the law's two commands over the first ``window`` seconds of the step: back-calculation, plain
    integration, and the law without saturation. ``series``: (key, label, factor from SI, (low, high) bound or None) of
    each command panel (:func:`command_series`)."""
    fig, axes = plt.subplots(1 + len(series), 1, figsize=(8, 8), sharex=True)
    top = axes[0]
    styles = {"anti_windup": ("tab:blue", "-"), "no_anti_windup": ("tab:red", "--"), "unsaturated": ("0.5", ":")}
    per_metre = from_si(1.0, LENGTH, length_unit)  # one factor
    for name, run in runs.items():
        color, ls = styles.get(name, ("k", "-"))
        t = np.asarray(run["t"])
        keep = t <= window
        ms = 1e3 * t[keep]
        top.plot(ms, per_metre * np.asarray(run["gap_error"])[keep], color=color, ls=ls, label=name.replace("_", " "))
        for ax, (key, _, factor, _) in zip(axes[1:], series):
            ax.plot(ms, factor * np.asarray(run[key])[keep], color=color, ls=ls)
    for ax, (_, label, factor, bound) in zip(axes[1:], series):
        for value in bound or ():
            ax.axhline(value * factor, color="k", lw=0.8)
        ax.set_ylabel(label)
    top.set_ylabel(f"gap error [{length_unit}]")
    axes[-1].set_xlabel(f"t [ms] (first {1e3 * window:g} ms)")
    top.legend(fontsize=8)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    top.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def command_series(law: dict, ampere_turns_unit: str) -> list[tuple]:
    """The anti-windup figure's command panels of an exported law (``ExportResult.law``): the hybrid's coil command
    (its +-limit drawn) and superconducting ampere-turns; a chopper's held command (voltage or current, its range drawn)
    and its second command."""
    per_at = from_si(1.0, AMPERE_TURNS, ampere_turns_unit)
    chopper = law.get("chopper")
    if chopper is None:
        limit = law["coil_limit"]
        return [("coil_command", f"coil command [{ampere_turns_unit}]", per_at, (limit, -limit)),
                ("sc_current", f"superconducting [{ampere_turns_unit}]", per_at, None)]
    current = (chopper["current_low"], chopper["current_high"])
    if chopper["current_loop"]:
        return [("current_command", f"current command [{ampere_turns_unit}]", per_at, current),
                ("integral_command", f"integrator's share [{ampere_turns_unit}]", per_at, None)]
    return [("voltage_command", "chopper voltage [V]", 1.0, (chopper["voltage_low"], chopper["voltage_high"])),
            ("current_command", f"current command [{ampere_turns_unit}]", per_at, current)]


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
    chopper = result.law.get("chopper")  # the module law's or the law of all modules' (a normal-conducting magnet's)
    if result.sweep:
        c = problem.section("constraints")
        bounds = {"max_sensitivity": c.max_sensitivity, "phase_margin": c.phase_margin, "delay_margin": c.delay_margin}
        coil_limit = problem.limits.coil_ampere_turns if chopper is None else dict((k, b) for k, b, _ in magnet_limits(problem))["current_swing"]
        names += save(sample_rate_sweep(result.sweep, bounds, coil_limit, d.ampere_turns, f"{problem.name}, {result.design} design",
                                        "coil" if chopper is None else "current swing"), out_dir, "sample_rate_sweep")
    if result.anti_windup:
        reached = any(r.get("samples_at_or_beyond_limit") for r in result.anti_windup["runs"].values())
        saturating = ("coil saturating" if chopper is None else "chopper saturating" if reached
                      else "the chopper's range not reached (anti_windup.scenario says why)")
        names += save(anti_windup_step(result.anti_windup["runs"], command_series(result.law, d.ampere_turns), d.length,
                                       f"{result.anti_windup.get('scenario', {}).get('name', 'step')} at {result.sample_rate_hz:g} Hz, {saturating}, "
                                       f"{result.anti_windup['plant']}"),
                      out_dir, "anti_windup_step")
    if result.eigenvalues:
        names += save(z_plane(result.eigenvalues, f"discrete closed loop, max |z| = {result.spectral_radius:.6f}"), out_dir, "z_plane")
    return names
