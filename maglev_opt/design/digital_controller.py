"""A controller made digital channel by channel: each channel's law, margins and sampled limits, the law of every
module, and which law the C step is.

Every controller is a list of channels (:mod:`maglev_opt.vehicle._channels`); each channel's continuous gains
become a digital law by Tustin pre-warped at that channel's own continuous crossover, analysed on the channel's
own sampled loop (its plant, its models), exactly as its tuner poses it. The law of every module
(:class:`~maglev_opt.model.sampled.VehicleLaw`) puts channel j's law on each of its rows. What the generated C is
follows from that law's data alone (:attr:`~maglev_opt.model.sampled.VehicleLaw.module_law`): rows that are the
identity with one law for all (the decentralized controller) make it the module law, flashed on every module's
controller and proven on the module loop; rows that combine modules (the modal controller) make it one central
step on every module's sensors, proven against the channel loops side by side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..analysis.robustness import exact_delay_margins
from ..analysis.sampled import SampledResponse, simulate_sampled
from ..model.loop_model import loop_model
from ..model.sampled import ChannelLoops, ControlLaw, SampledLoop, VehicleLaw, sampled_loop
from ..problem import Problem
from .digital import digital_law, loop_margins, problem_chopper
from .sampled_check import discrete_check


@dataclass(frozen=True)
class DigitalLoop:
    """One channel's loop made digital: the module loop of a decentralized controller, or one channel of a modal one."""

    gains: list[float]
    continuous: dict  # margins of the continuous loop at the loop's nominal plant ({} when it is unstable)
    crossover: float | None  # its gain crossover, where Tustin is pre-warped
    loop: SampledLoop
    law: ControlLaw
    discrete: dict
    spectral_radius: float
    eigenvalues: list
    limits: list  # discrete_check at the sample rate


def digital_loop(problem: Problem, gains, sample_rate_hz: float, channel=None) -> DigitalLoop:
    """The continuous margins, the pre-warped Tustin law and the sampled loop's figures of one loop: a ``channel``'s
    (:class:`~maglev_opt.vehicle.Channel`) at its plant and its models, by default the module loop."""
    model = loop_model(problem)
    plant = None if channel is None else channel.plant
    # The tuner's convention: the delay-free loop times the exact e^{-jwT} (the crossover, the Tustin prewarp frequency,
    # is the same as the Pade loop's: both delays are all-pass).
    found = exact_delay_margins(model, gains, plant)
    cont = dict(found[0].to_dict(), delay_model=found[2]) if found is not None else {}
    crossover = cont.get("crossover_frequency") if cont and math.isfinite(cont.get("crossover_frequency", math.nan)) else None
    loop = sampled_loop(model, sample_rate_hz, problem.section("controller").computation_delay, plant=plant)
    law = digital_law(problem, gains, loop.period, crossover)
    rob, rho, eig = loop_margins(loop, law)
    return DigitalLoop(list(map(float, gains)), cont, crossover, loop, law, rob, rho, eig,
                       discrete_check(problem, gains, sample_rate_hz, crossover, channel=channel))


class ModuleRun(NamedTuple):
    """One scenario of a law on the loops its C closes, as the modules see it (arrays (N+1, modules))."""

    response: SampledResponse
    gap_error: np.ndarray  # each module's gap error
    coil_command: np.ndarray  # each module's coil command, after saturation (a normal-conducting magnet's voltage)
    # each module's superconducting ampere-turns: the analog side's on the module loop, the law's module commands on
    # the channel loops (whose analog side is per channel); a normal-conducting magnet's second command (the integrator's
    # share of its current command, or the current command a voltage drive's voltage stands for)
    sc: np.ndarray


@dataclass(frozen=True)
class DigitalController:
    """A controller (:class:`~maglev_opt.vehicle.Controller`) with every channel made digital at one sample rate."""

    channels: tuple  # the controller's channels (maglev_opt.vehicle.Channel), in order
    loops: tuple[DigitalLoop, ...]  # one per channel
    law: VehicleLaw  # every module: channel j's law on each of its rows, saturated per module

    @property
    def spectral_radius(self) -> float:
        return max(d.spectral_radius for d in self.loops)

    @property
    def c_law(self) -> ControlLaw | VehicleLaw:
        """The law the C step implements (:attr:`VehicleLaw.c_law`): the module law, or the central law of all modules."""
        return self.law.c_law

    @property
    def local(self) -> bool:
        """Whether the C is the module law, run by each module's controller on its own sensors (see the module's docstring)."""
        return self.law.module_law is not None

    @property
    def plant(self) -> SampledLoop | ChannelLoops:
        """The loops the C closes in its proofs: the module loop for the module law, else the channel loops side by side
        (exact on the rigid body: W W^T = I, the force-free combinations move nothing)."""
        if self.local:
            return self.loops[0].loop
        return ChannelLoops(tuple(d.loop for d in self.loops), self.law.rows)

    @property
    def nonlinear_magnet(self) -> bool:
        """Whether :meth:`run` can put the nonlinear magnet K (I0 + Ic)^2 / z^2 in the loop: on the module loop, with the
        problem's operating point (the channel loops are the rigid body's, linear)."""
        plant = self.plant
        return (self.local and plant.plant.magnet_constant is not None and plant.model.structure.stiffness_on_gap
                and not plant.model.structure.normal_conducting)

    def run(self, law: ControlLaw | VehicleLaw, scenario, *, nonlinear: bool = False) -> ModuleRun:
        """``law`` (a variant of :attr:`c_law`: unsaturated, without anti-windup) in one scenario on :attr:`plant`."""
        plant = self.plant
        if self.local:
            r = simulate_sampled(plant, law, scenario, nonlinear=nonlinear)
            sc = r.second if law.chopper is not None else r.output("sc_ampere_turns")[:, None]
            return ModuleRun(r, r.output("gap_error")[:, None], r.commands[:, :1], sc)
        if nonlinear:
            raise ValueError("the channel loops are the rigid body's linear loops: no nonlinear magnet")
        coil, sc = [], []

        def step(*args):
            out = law.step(*args)
            coil.append(out[1])
            sc.append(out[2])
            return out

        r = simulate_sampled(plant, law, scenario, step=plant.module_step(step))
        return ModuleRun(r, r.y[:, 0::len(plant.output_names)] @ plant.rows, np.array(coil), np.array(sc))


def digital_controller(problem: Problem, controller, sample_rate_hz: float | None = None, gains=None) -> DigitalController:
    """``controller`` (a :class:`~maglev_opt.vehicle.Controller`) made digital at ``sample_rate_hz`` (default
    ``controller.sample_rate``): each channel by :func:`digital_loop` with its gains (or ``gains``, one
    [Ka, Kv, Ki, Kf] per channel), the law of every module saturated at the coil limit with ``controller.anti_windup``."""
    ctrl = problem.section("controller")
    fs = ctrl.sample_rate_hz if sample_rate_hz is None else sample_rate_hz
    rows = controller.gains if gains is None else gains
    loops = tuple(digital_loop(problem, g, fs, channel=ch) for ch, g in zip(controller.channels, rows, strict=True))
    per_row = tuple(d.law for ch, d in zip(controller.channels, loops) for _ in range(ch.rows.shape[0]))
    chopper = problem_chopper(problem)
    law = VehicleLaw(per_row, controller.measurement, problem.limits.coil_ampere_turns if chopper is None else math.inf,
                     ctrl.anti_windup == "back_calculation", chopper)
    return DigitalController(tuple(controller.channels), loops, law)


__all__ = ["DigitalController", "DigitalLoop", "ModuleRun", "digital_controller", "digital_loop"]
