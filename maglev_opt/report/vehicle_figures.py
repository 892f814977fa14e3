"""Vehicle figures in the problem's display units: body motions (Fig. 8/9 analogues), the gap at each module, sway/yaw recovery.

Two rules keep them to what an engineer reads: a motion that is zero to rounding (a symmetric gust's sway, pitch and
yaw: 1e-16 of the heave) is said so in its panel, not drawn as a curve of noise (:func:`zero_panel`), and modules
whose gap curves are the same (or the same with the sign reversed, the mirror module) are drawn as one line labelled
with its members (:func:`module_groups`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..jobs.run_result import car_description
from ..jobs.vehicle import magnet_count
from ..units import LENGTH, from_si
from . import figures

plt = figures.plt
ANGLES = ("theta", "psi", "phi")
#: Two modules' gap curves are one line where they differ by less than this fraction of the largest module peak. The
#: curves of symmetric modules agree to 1e-16 to 1e-12 of it (rounding: the worksheet car's gust, descent and lateral
#: gust); the closest distinct pair differs by 3e-2 (the lateral gust). 1e-6 lies four decades above rounding and
#: four below any difference a figure resolves (a line is 1e-3 of its axis), so it only merges curves that coincide.
SAME_CURVE = 1e-6
ZERO_TO_ROUNDING = figures.ZERO_TO_ROUNDING


def _series(response, name, length_unit):
    v = response.output(name)
    return np.degrees(v) if name in ANGLES else np.asarray(v) * from_si(1.0, LENGTH, length_unit)


def _unit(name, length_unit):
    return "deg" if name in ANGLES else length_unit


def _label(name, length_unit):
    return f"{name} [{_unit(name, length_unit)}]"


def _reference(response) -> float:
    """The largest peak of the car's motions and module gaps in SI (m and rad together: a radian of pitch or yaw moves
    a module by the car's lever arm, metres, so the two are of one scale for the rounding test). Every motion, not
    only the figure's: a gust that rolls the car alone leaves heave, sway, pitch and yaw all zero to rounding."""
    names = [n for n in response.system.output_names if n in ("z", "y", *ANGLES) or n.startswith("gap_error")]
    return max((float(np.max(np.abs(response.output(n)), initial=0.0)) for n in names), default=0.0)


def zero_panel(ax, peak: float, unit: str, t=None) -> None:
    """Say in the panel that its signal is zero to rounding, with its peak (display units), instead of drawing it;
    the time axis still spans ``t`` (no artist is drawn for it)."""
    if t is not None and len(t):
        ax.update_datalim([(float(t[0]), 0.0), (float(t[-1]), 0.0)])
        ax.autoscale_view()
    ax.text(0.5, 0.5, f"zero to rounding (peak {peak:.1g} {unit})", transform=ax.transAxes, ha="center", va="center",
            fontsize=9, color="0.35")
    ax.set_yticks([])


def _panel(ax, r, name, length_unit, reference: float) -> None:
    """One motion: its curve, or the zero-to-rounding note where its peak is below ZERO_TO_ROUNDING of ``reference``."""
    si_peak = float(np.max(np.abs(r.output(name)), initial=0.0))
    values = _series(r, name, length_unit)
    if si_peak <= ZERO_TO_ROUNDING * reference:
        zero_panel(ax, float(np.max(np.abs(values), initial=0.0)), _unit(name, length_unit), r.t)
    else:
        ax.plot(r.t, values)
    ax.set_ylabel(_label(name, length_unit))


def motions(study, scenario: str, length_unit: str):
    r = study.responses[scenario]
    names = ("z", "y", "theta", "psi")
    reference = _reference(r)
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for ax, name in zip(axes.flat, names):
        _panel(ax, r, name, length_unit, reference)
        ax.set_title({"z": "heave", "y": "sway", "theta": "pitch", "psi": "yaw"}[name])
        ax.grid(True, alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(f"{study.problem.name}: {scenario} ({study.form})")
    fig.tight_layout()
    return fig


def module_groups(curves, rtol: float = SAME_CURVE) -> list[tuple[list[int], list[int]]]:
    """Modules with the same curve: (indices whose curve is the group's first one's, indices whose curve is its mirror
    image, minus it), each within ``rtol`` of the largest peak of all the curves; in the order of the first members."""
    curves = [np.asarray(c, dtype=float) for c in curves]
    tol = rtol * max((float(np.max(np.abs(c), initial=0.0)) for c in curves), default=0.0)
    groups: list[tuple[list[int], list[int]]] = []
    for i, c in enumerate(curves):
        for same, mirror in groups:
            lead = curves[same[0]]
            if np.max(np.abs(c - lead), initial=0.0) <= tol:
                same.append(i)
                break
            if np.max(np.abs(c + lead), initial=0.0) <= tol:
                mirror.append(i)
                break
        else:
            groups.append(([i], []))
    return groups


def _numbers(indices: list[int]) -> str:
    """Module numbers (1-based), a run of three or more as "first-last": [0, 1, 2, 4] -> "1-3, 5"."""
    runs: list[list[int]] = []
    for n in sorted(i + 1 for i in indices):
        if runs and n == runs[-1][-1] + 1:
            runs[-1].append(n)
        else:
            runs.append([n])
    return ", ".join(f"{r[0]}-{r[-1]}" if len(r) > 2 else ", ".join(map(str, r)) for r in runs)


def group_label(same: list[int], mirror: list[int], word: str = "module") -> str:
    """"module 1", "modules 1, 3, 5 (mirror: 2, 4, 6)": the group's members, 1-based (``word``: "magnet" on a car of magnets)."""
    text = f"{word}{'s' if len(same) > 1 else ''} {_numbers(same)}"
    return text + (f" (mirror: {_numbers(mirror)})" if mirror else "")


def module_gaps(study, scenario: str, length_unit: str):
    """The gap error at each module, one line per distinct curve (modules with the same curve or its mirror image
    drawn once, labelled with their numbers)."""
    r = study.responses[scenario]
    # Every magnet's gap (the worksheet's 12 modules, the Transrapid section's 32 magnets): the outputs the car has.
    count = magnet_count(r.system)
    word = car_description(study.problem)["magnet_word"]
    series = [_series(r, f"gap_error_{i + 1}", length_unit) for i in range(count)]
    groups = module_groups(series)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for same, mirror in groups:
        ax.plot(r.t, series[same[0]], lw=1, label=group_label(same, mirror, word))
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"gap error [{length_unit}]")
    ax.set_title(f"Gap at each {word}: {scenario} ({study.form})")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2 if len(groups) > 6 else 1, title=f"{len(groups)} distinct curve{'s' if len(groups) > 1 else ''} "
              f"(equal within {SAME_CURVE:g} of the peak; mirror: sign reversed)", title_fontsize=7)
    return fig


def recovery(study, length_unit: str):
    r = study.responses["lateral_gust"]
    names = ("y", "psi", "phi")
    reference = _reference(r)
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for ax, name in zip(axes, names):
        _panel(ax, r, name, length_unit, reference)
        ax.grid(True, alpha=0.3)
    axes[0].set_title(f"Lateral gust: sway, yaw and roll of the body ({study.form})")
    axes[-1].set_xlabel("time [s]")
    return fig


def write_all(study, out_dir: Path) -> list[str]:
    unit = study.problem.display.length
    names = []
    for scenario in ("gust", "descent"):
        if scenario in study.responses:
            names += figures.save(motions(study, scenario, unit), out_dir, f"vehicle_{scenario}")
            names += figures.save(module_gaps(study, scenario, unit), out_dir, f"module_gaps_{scenario}")
    if "lateral_gust" in study.responses:
        names += figures.save(recovery(study, unit), out_dir, "sway_yaw_recovery")
        names += figures.save(module_gaps(study, "lateral_gust", unit), out_dir, "module_gaps_lateral_gust")
    return names
