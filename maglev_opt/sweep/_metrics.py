"""The sweep's per-design columns, read from the one analysis layer: the pure check's peaks, Ms and margins, dominant mode."""

from __future__ import annotations

import numpy as np

from ..analysis.check import time_peaks
from ..analysis.responses import Scenario
from ..analysis.robustness import margins
from ..model.closed_loop import StateSpace

#: Peak kinds a sweep records (analysis.limits.TIME_KINDS), with the column stem each gets. A normal-conducting magnet
#: has no control coil: its coil's current is the magnet's whole current, whose swing (current_swing) the column holds.
PEAK_OUTPUTS = {"gap_error": "peak_gap_error", "coil_current": "peak_coil_current"}
_NORMAL_CONDUCTING_KIND = {"coil_current": "current_swing"}
#: The margins' columns (analysis.robustness.margins; its convention: inf where a margin does not exist).
MARGIN_COLUMNS = ("Ms", "gain_margin_lower", "gain_margin_upper", "phase_margin", "delay_margin")


def scenario_peaks(model, gains, plant, scenarios: dict[str, Scenario]) -> dict[str, float]:
    """``<scenario>_<stem>`` -> the largest |output| of every scenario (its worst sign pattern) and PEAK_OUTPUTS, as the
    pure check reads it (:func:`maglev_opt.analysis.check.time_peaks`: the accurate delay model, every peak refined)."""
    P = np.array([[plant.mass], [plant.stiffness], [plant.current_gain]])
    found = time_peaks(model, gains, P, list(scenarios.values()))

    def kind_of(kind):
        return kind if kind in found.kinds else _NORMAL_CONDUCTING_KIND[kind]

    return {f"{name}_{stem}": float(found.value[(name, kind_of(kind))][0]) for name in scenarios for kind, stem in PEAK_OUTPUTS.items()}


def loop_figures(loop_gain: StateSpace, delay: float = 0.0) -> dict:
    """The MARGIN_COLUMNS of :func:`maglev_opt.analysis.robustness.margins` (SI: rad, s); ``delay``: an exact
    e^{-sT} in series with ``loop_gain`` (the tuner's check reads margins with the exact delay too)."""
    r = margins(loop_gain, delay=delay)
    return {k: getattr(r, k) for k in MARGIN_COLUMNS}


def dominant_mode(system: StateSpace) -> dict:
    """Natural frequency and damping of the slowest oscillatory closed-loop pole pair (None without one).

    This is the "achieved bandwidth": for the closed form it is exactly the
    specified wCL, because its characteristic polynomial is
    (s + wOL)(s^2 + 2 zeta wCL s + wCL^2).
    """
    poles = system.poles
    pair = poles[poles.imag > 1e-9 * np.abs(poles)]
    if pair.size == 0:
        return {"bandwidth": None, "damping": None}
    p = pair[np.argmin(np.abs(pair.real))]
    return {"bandwidth": float(abs(p)), "damping": float(-p.real / abs(p))}
