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


def saturating_step(step, unsaturated_peak: float, coil_limit: float) -> tuple[object, float]:
    """(the step scaled so that the unsaturated coil command peaks at ANTI_WINDUP_OVERDRIVE times the limit, the scale);
    a step that already drives the coil that far is kept (scale 1)."""
    from ..vehicle import scaled_scenario

    scale = max(1.0, ANTI_WINDUP_OVERDRIVE * coil_limit / unsaturated_peak) if unsaturated_peak > 0 else 1.0
    if scale == 1.0:
        return step, 1.0
    return dataclasses.replace(scaled_scenario(step, 1.0 / scale), name=f"{step.name} x {scale:.4g}"), scale


def anti_windup_scenario(scale: float, step) -> dict:
    """The scenario block of an anti-windup demonstration: the (scaled) step and why it was scaled."""
    return {"name": step.name, "scale": scale, "overdrive": ANTI_WINDUP_OVERDRIVE,
            "why": "the problem's step scaled until the unsaturated law's coil command peaks at "
                   f"{ANTI_WINDUP_OVERDRIVE:g} x the coil limit, so that the coil saturates" if scale > 1 else "the problem's step"}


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
    unsaturated_peak = float(np.max(np.abs(digital.run(law.linear(), step).coil_command)))
    scenario, scale = saturating_step(step, unsaturated_peak, law.coil_limit)
    plant = "nonlinear magnet K (I0 + Ic)^2 / z^2" if nonlinear else "linearized magnet"
    out = {"plant": plant if digital.local else f"{plant}, the channels' loops side by side", "runs": {},
           "scenario": anti_windup_scenario(scale, scenario)}
    runs = {"anti_windup": dataclasses.replace(law, anti_windup=True), "no_anti_windup": dataclasses.replace(law, anti_windup=False),
            "unsaturated": law.linear()}
    for name, one in runs.items():
        run = digital.run(one, scenario, nonlinear=nonlinear)
        worst = int(np.argmax(np.max(np.abs(run.gap_error), axis=0)))
        g = run.gap_error[:, worst]
        sign = np.sign(g[np.argmax(np.abs(g))])
        entry = {"peak_gap_error": float(np.max(np.abs(g))), "overshoot": float(max(0.0, -sign * np.min(sign * g))),
                 "peak_sc_current": float(np.max(np.abs(run.sc))), "peak_coil_command": float(np.max(np.abs(run.coil_command))),
                 "final_gap_error": float(g[-1])}
        if digital.local:  # only the module loop carries a magnet that can touch the rail
            entry["gap_contact_time"] = run.response.contact_time
        entry["samples_at_or_beyond_limit"] = int(np.sum(np.any(np.abs(run.coil_command) >= law.coil_limit, axis=1)))
        if run.gap_error.shape[1] > 1:
            entry["module"] = worst + 1
        entry.update(t=run.response.t.tolist()[::4], gap_error=g.tolist()[::4], coil_command=run.coil_command[::4, worst].tolist(),
                     sc_current=run.sc[::4, worst].tolist())
        out["runs"][name] = entry
    return out
