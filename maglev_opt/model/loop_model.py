"""From a validated problem to the loop the numerics use: structure, plant parameters and the slips corrected."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from ..problem import Problem
from ..schema.controller import ignored_structure_note
from ..schema.magnet import NormalConductingCoil, normal_conducting_coil
from .closed_loop import LoopStructure, StateSpace, evaluate, evaluate_loop_gain
from .magnet import OperatingPoint, operating_point

CORRECTIONS = {
    1: "slip 1: the gust enters through 1/D = 1/(m + Kf KIc Ka), as the algebraic loop requires, not 1/m (worksheet eq. 17)",
    2: "slip 2: the magnet stiffness acts on the gap, Kz (x - g), not on the absolute position Kz x",
    4: "slip 4: one cant angle is used for module forces, pitch and yaw (the worksheet mixes 37 and 35 deg)",
}
WORKSHEET_SLIPS = {
    1: "slip 1 kept: Fd divided by m instead of D in eq. 17 (gust peak 0.0038 in instead of 0.00142 in)",
    2: "slip 2 kept: stiffness on absolute position, Kz x",
    3: "slip 3: part 1 (m 50500, Kz 281000, KI 3372000) and part 2.5 parameter sets disagree; part 2.5 is used",
    4: "slip 4 kept: 37 deg in the pitch equation, 35 deg elsewhere",
    5: "slip 5: Kv printed as 1/wz; the numbers (and this tool) use Kv = 2/wz",
    6: "slip 6 kept: pitch and yaw inertia 882,500 slug ft^2, a radius of gyration of 14.5 ft (a uniform car about 50 ft long) "
       "while the modules span 113.4 ft",
}
#: Corrections of the vehicle's body (the loop's are in CORRECTIONS): physics mode, unless the problem sets the inertias.
VEHICLE_CORRECTIONS = {
    6: "slip 6: pitch and yaw inertia of a uniform car spread over the module span, m l^2/12 = 4.49e6 slug ft^2 "
       "for the worksheet's car (not 882,500 slug ft^2: a radius of gyration of 14.5 ft, a car about 50 ft long)",
}


@dataclass(frozen=True)
class LoopModel:
    """Everything needed to evaluate the problem's closed loop for any gains."""

    structure: LoopStructure
    plant: OperatingPoint
    #: The closed loop's ``loop`` input, ``structure.loop_names``: (coil time constant, sensor bandwidth, delay), then a
    #: normal-conducting magnet's :attr:`NormalConductingCoil.loop_parameters`.
    loop_parameters: tuple[float, ...]
    corrections: tuple[str, ...]
    notes: tuple[str, ...]
    #: The zero-order hold and the computation delay of a digital controller, (c + 1/2) T [s], already in the loop's
    #: delay (``loop_parameters[2]`` includes it): the continuous loop that stands for the sampled one (the tuner's
    #: model of it, :meth:`with_sampling`). 0 for the problem's own loop, the only one the sampled loop discretizes.
    sampling_delay: float = 0.0
    #: A normal-conducting magnet's coil and chopper (None for the hybrid magnet).
    coil: NormalConductingCoil | None = None

    @property
    def current_bandwidth(self) -> float | None:
        """A normal-conducting magnet's current bandwidth wc [rad/s] (the closed form's fourth pole follows from it)."""
        return self.coil.current_bandwidth if self.coil is not None else None

    def closed_loop(self, gains, plant: OperatingPoint | None = None) -> StateSpace:
        return evaluate(self.structure, list(gains), (plant or self.plant).parameters, list(self.loop_parameters))

    def loop_gain(self, gains, plant: OperatingPoint | None = None) -> StateSpace:
        return evaluate_loop_gain(self.structure, list(gains), (plant or self.plant).parameters, list(self.loop_parameters))

    @property
    def without_delay(self) -> LoopModel:
        """The same loop with its delay removed: times the exact e^{-sT} it is the loop with the true delay."""
        return replace(self, structure=replace(self.structure, pade_order=0, pade_sections=1))

    def with_delay_sections(self, sections: int, order: int | None = None) -> LoopModel:
        """The delay as ``sections`` Pade approximants (of ``order``, default the problem's) of delay/sections in
        cascade: more sections and a higher order converge to the exact delay."""
        return replace(self, structure=replace(self.structure, pade_sections=sections, pade_order=order or self.structure.pade_order))

    @property
    def delay(self) -> float:
        return self.loop_parameters[2] if self.structure.pade_order else 0.0

    @property
    def ideal(self) -> LoopModel:
        """The same plant with coil, sensor and delay dynamics removed (the closed form's assumption); a normal-conducting
        magnet keeps its current's dynamics, which its closed form places."""
        s = self.structure
        return replace(self, structure=LoopStructure(stiffness_on_gap=s.stiffness_on_gap, disturbance_over_D=s.disturbance_over_D,
                                                     magnet=s.magnet),
                       loop_parameters=(0.0, 0.0, 0.0) + tuple(self.loop_parameters[3:]), sampling_delay=0.0)

    def with_sampling(self, period: float, computation_delay: int, pade_order: int) -> LoopModel:
        """The continuous loop that stands for the loop sampled every ``period`` s: the zero-order hold and
        ``computation_delay`` whole samples added to the loop's delay, (c + 1/2) T in all.

        Below the Nyquist frequency a zero-order hold is a delay of T/2 (its gain is sinc(wT/2), 1 - 1e-4 at the
        crossover at 4 kHz). The delay takes the structure's Pade order, or ``pade_order`` (the problem's
        ``loop.pade_order``) when the loop had no delay. The result records the addition as :attr:`sampling_delay`;
        the sampled loop itself is discretized from the problem's own loop, which holds the hold exactly.
        """
        if self.sampling_delay:
            raise ValueError("the loop model already holds a sampling delay; start from the problem's own loop model")
        if not (period > 0 and math.isfinite(period)) or computation_delay < 0:
            raise ValueError(f"a sample period must be positive and finite and the computation delay >= 0, not {period}, {computation_delay}")
        extra = (computation_delay + 0.5) * period
        tau, w_sensor, delay, *magnet = self.loop_parameters
        structure = replace(self.structure, pade_order=self.structure.pade_order or pade_order)
        return replace(self, structure=structure, loop_parameters=(tau, w_sensor, delay + extra, *magnet), sampling_delay=extra)


def loop_model(problem: Problem) -> LoopModel:
    """The loop a problem describes, in its mode."""
    plant = operating_point(problem.plant)
    loop = problem.loop
    if problem.mode == "worksheet":
        notes = tuple(WORKSHEET_SLIPS.values())
        if loop.coil_time_constant or loop.sensor_bandwidth or loop.delay:
            notes += ("worksheet mode: the [loop] dynamics in the problem file are ignored (the worksheet's loop is ideal)",)
        ignored = ignored_structure_note(problem)
        if ignored:
            notes += (ignored,)
        return LoopModel(LoopStructure.worksheet(), plant, (0.0, 0.0, 0.0), (), notes)
    structure = LoopStructure.physics(loop.coil_time_constant, loop.sensor_bandwidth, loop.delay, loop.pade_order)
    notes = (WORKSHEET_SLIPS[5],)
    if plant.derivation == "first principles":
        notes += ("Kz and KIc derived from first principles: Kz = 2 F0 / z0, KIc = 2 F0 / I0 (CasADi Jacobian of K I^2 / z^2)",)
    parameters = (loop.coil_time_constant, loop.sensor_bandwidth, loop.delay)
    magnet = problem.section("magnet")
    if not magnet.normal_conducting:
        return LoopModel(structure, plant, parameters, tuple(CORRECTIONS.values()), notes)
    coil = normal_conducting_coil(magnet, problem.plant)
    notes += (f"normal-conducting magnet: the current an electrical state of bandwidth {coil.current_bandwidth:.6g} rad/s "
              + ("(the inner current loop's)" if coil.current_loop else "(the coil's own R / L0: no inner current loop)")
              + f", L0 = {coil.inductance:.6g} H ({coil.inductance_from}), the back-EMF of the gap's motion in the loop; "
              "the integrator is the controller's own state",)
    return LoopModel(replace(structure, magnet="normal_conducting"), plant, parameters + coil.loop_parameters,
                     tuple(CORRECTIONS.values()), notes, coil=coil)
