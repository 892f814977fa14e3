"""Anti-windup shown with the coils saturating: the problem's step scaled up until the unsaturated law overdrives the
coil, run with back-calculation, with plain integration and unsaturated.

On the car (physics mode) it is the guideway step passing under the car, on the nonlinear magnets
(:func:`~maglev_opt.jobs.export_car.car_anti_windup`); without the car, on the loops the C closes
(:func:`loop_anti_windup`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..design.digital_controller import DigitalController

#: The anti-windup demonstration drives the coil this far past its limit: the step irregularity is scaled up until the
#: unsaturated law's coil command peaks at this multiple of the limit (anti-windup only acts when a coil saturates; on the
#: car it is the passing step, the physical case).
ANTI_WINDUP_OVERDRIVE = 2.0
#: A normal-conducting magnet's law saturates at its whole current range (0 to I_max), which only a disturbance of the
#: order of the air gap reaches: on the linearized loops the C closes, the demonstration's step is scaled no further than
#: to an unsaturated gap error of this fraction of the nominal gap (beyond it the linearized magnet means nothing; at 8 mm
#: on an 8 mm gap the urban car's loops escape with or without anti-windup).
LINEAR_GAP_FRACTION = 0.5


def saturating_step(step, unsaturated_peak: float, coil_limit: float, largest_scale: float = float("inf")) -> tuple[object, float]:
    """(the step scaled so that the unsaturated coil command peaks at ANTI_WINDUP_OVERDRIVE times the limit, no further
    than ``largest_scale``, the scale); a step that already drives the coil that far is kept (scale 1)."""
    from ..vehicle import scaled_scenario

    scale = max(1.0, ANTI_WINDUP_OVERDRIVE * coil_limit / unsaturated_peak) if unsaturated_peak > 0 else 1.0
    scale = max(1.0, min(scale, largest_scale))
    if scale == 1.0:
        return step, 1.0
    return dataclasses.replace(scaled_scenario(step, 1.0 / scale), name=f"{step.name} x {scale:.4g}"), scale


def command_keys(law) -> tuple[str, str]:
    """The names of a demonstration's two command series: the hybrid's coil command and superconducting current, or a
    chopper's commands (:attr:`~maglev_opt.model.sampled.ControlLaw.command_names`)."""
    return ("coil_command", "sc_current") if law.chopper is None else law.command_names


def anti_windup_scenario(scale: float, step, capped: bool = False) -> dict:
    """The scenario block of an anti-windup demonstration: the (scaled) step and why it was scaled (``capped``: no further
    than :data:`LINEAR_GAP_FRACTION` of the nominal gap)."""
    if capped:
        why = (f"the problem's step scaled until the unsaturated gap error peaks at {LINEAR_GAP_FRACTION:g} x the nominal gap "
               "(a normal-conducting magnet's current range saturates only near rail contact, where the linearized magnet "
               f"means nothing; {ANTI_WINDUP_OVERDRIVE:g} x the range would need a larger step)")
    elif scale > 1:
        why = (f"the problem's step scaled until the unsaturated law's coil command peaks at {ANTI_WINDUP_OVERDRIVE:g} x the "
               "coil limit, so that the coil saturates")
    else:
        why = "the problem's step"
    return {"name": step.name, "scale": scale, "overdrive": ANTI_WINDUP_OVERDRIVE, "why": why}


def loop_anti_windup(digital: DigitalController, step) -> dict:
    """The step irregularity with the coils saturating, on the loops the C closes (:attr:`DigitalController.plant`):
    back-calculation, plain integration and the unsaturated law of the C (:attr:`DigitalController.c_law`).

    The step is scaled by :func:`saturating_step` on the unsaturated law's coil command (linearized magnet). The runs
    are on the nonlinear magnet K (I0 + Ic)^2 / z^2 where the loop can carry it (the module loop with the problem's
    operating point), else linearized; the series are the module whose gap error peaks highest (the peaks are over
    every module).
    """
    law = digital.c_law
    nonlinear = digital.nonlinear_magnet
    linear = digital.run(law.linear(), step)
    unsaturated_peak = float(np.max(np.abs(linear.coil_command)))
    largest = float("inf")
    if law.chopper is not None:
        gap = digital.loops[0].loop.model.plant.gap  # the problem's nominal gap (a channel's plant has none)
        largest = LINEAR_GAP_FRACTION * gap / float(np.max(np.abs(linear.gap_error)))
    scenario, scale = saturating_step(step, unsaturated_peak, law.command_limit, largest)
    plant = "nonlinear magnet K (I0 + Ic)^2 / z^2" if nonlinear else "linearized magnet"
    out = {"plant": plant if digital.local else f"{plant}, the channels' loops side by side", "runs": {},
           "scenario": anti_windup_scenario(scale, scenario, capped=scale == largest)}
    runs = {"anti_windup": dataclasses.replace(law, anti_windup=True), "no_anti_windup": dataclasses.replace(law, anti_windup=False),
            "unsaturated": law.linear()}
    for name, one in runs.items():
        run = digital.run(one, scenario, nonlinear=nonlinear)
        worst = int(np.argmax(np.max(np.abs(run.gap_error), axis=0)))
        g = run.gap_error[:, worst]
        sign = np.sign(g[np.argmax(np.abs(g))])
        first, second = command_keys(law)
        entry = {"peak_gap_error": float(np.max(np.abs(g))), "overshoot": float(max(0.0, -sign * np.min(sign * g))),
                 f"peak_{second}": float(np.max(np.abs(run.sc))), f"peak_{first}": float(np.max(np.abs(run.coil_command))),
                 "final_gap_error": float(g[-1])}
        if digital.local:  # only the module loop carries a magnet that can touch the rail
            entry["gap_contact_time"] = run.response.contact_time
        entry["samples_at_or_beyond_limit"] = int(np.sum(np.any(law.saturated(run.coil_command, run.sc), axis=1)))
        if run.gap_error.shape[1] > 1:
            entry["module"] = worst + 1
        entry.update({"t": run.response.t.tolist()[::4], "gap_error": g.tolist()[::4], first: run.coil_command[::4, worst].tolist(),
                      second: run.sc[::4, worst].tolist()})
        out["runs"][name] = entry
    return out
