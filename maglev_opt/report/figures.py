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
