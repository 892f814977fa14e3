"""The ``[magnet]`` problem-file section: the magnet's technology and, for a normal-conducting magnet, its coil and chopper.

``kind = "hybrid"`` (the default) is the worksheet's magnet: a superconducting coil that is the PI's integrator beside a
control coil that carries the fast current, limited by ``limits.coil_ampere_turns`` and
``limits.superconductor_ramp_rate``. ``kind = "normal_conducting"`` is the EMS magnet of Transrapid- and HSST-class
vehicles: one copper coil on a voltage-limited chopper, the integrator in the controller, the coil's current an
electrical state (``model/closed_loop.py`` writes both loops).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from .. import units as U
from ..errors import ProblemError
from ..problem import key

#: The keys only a normal-conducting magnet reads.
NORMAL_CONDUCTING_KEYS = ("count", "turns", "resistance", "inductance", "voltage_limit", "current_limit",
                          "saturation_flux_density", "current_loop", "current_loop_bandwidth")
#: mu0 [H/m]: the flux density of an ideal magnetic circuit, B = mu0 N I / (2 z) (two air gaps in series, iron of no
#: reluctance), behind the inductance L(z) = 2 K N^2 / z that follows from the force law's constant K = mu0 A / 4.
MU0 = 4e-7 * math.pi


@dataclass(frozen=True)
class MagnetSpec:
    kind: str = key(str, "hybrid", choices=("hybrid", "normal_conducting"),
                    doc="hybrid: the worksheet's superconducting integrator beside a control coil; normal_conducting: one coil "
                        "on a voltage-limited chopper, the integrator in the controller, the current an electrical state")
    count: int = key(int, 1, minimum=1, maximum=1000,
                     doc="normal_conducting: how many magnets share the plant's load (plant.mass is what the loop carries, the "
                         "car's; each of its magnets carries 1/count of it): the coil keys are one magnet's, and so is its "
                         "ideal inductance 2 (K / count) N^2 / z0")
    turns: float = key(U.DIMENSIONLESS, 0.0, nonnegative=True, example="250",
                       doc="normal_conducting: the coil's turns N (its current is plant.nominal_ampere_turns / N at the operating point)")
    resistance: float = key(U.RESISTANCE, 0.0, nonnegative=True, example='"0.4 ohm"', doc="normal_conducting: the coil's resistance R")
    inductance: float = key(U.INDUCTANCE, 0.0, nonnegative=True, example='"60 mH"',
                            doc="normal_conducting: the coil's inductance L0 at the nominal gap (L(z) = L0 z0 / z); 0: that of an "
                                "ideal magnetic circuit, 2 K N^2 / z0 from one magnet's force-law constant K")
    voltage_limit: float = key(U.VOLTAGE, 0.0, nonnegative=True, example='"440 V"',
                               doc="normal_conducting: the chopper's largest voltage |V| (its DC link)")
    current_limit: float = key(U.CURRENT, 0.0, nonnegative=True, example='"80 A"',
                               doc="normal_conducting: the largest coil current |I| (chopper and coil rating)")
    saturation_flux_density: float = key(U.FLUX_DENSITY, 0.0, nonnegative=True, example='"1.5 T"',
                                         doc="normal_conducting: the largest gap flux density before the iron saturates")
    current_loop: bool = key(bool, True, doc="normal_conducting: an inner current loop on the chopper (V = R I + L0 wc (Ic - I)) "
                                             "of bandwidth current_loop_bandwidth; false: the chopper's voltage R Ic, the coil's "
                                             "own R / L0 the current's bandwidth")
    current_loop_bandwidth: float = key(U.ANGULAR_FREQUENCY, 0.0, nonnegative=True, example='"200 Hz"',
                                        doc="normal_conducting: the inner current loop's bandwidth wc (required with current_loop)")

    @property
    def normal_conducting(self) -> bool:
        return self.kind == "normal_conducting"


def _check_magnet(problem) -> None:
    spec: MagnetSpec = problem.section("magnet")
    source = problem.source
    if not spec.normal_conducting:
        for name in NORMAL_CONDUCTING_KEYS:
            if problem.gives(f"magnet.{name}"):
                raise ProblemError(source, f"magnet.{name}", "a normal-conducting magnet's key on a hybrid magnet",
                                   f'set magnet.kind = "normal_conducting", or remove magnet.{name}')
        return
    if problem.mode == "worksheet":
        raise ProblemError(source, "magnet.kind", "worksheet mode is the worksheet's hybrid magnet",
                           'set model.mode = "physics" for a normal-conducting magnet, or remove magnet.kind')
    required = {"turns": "250", "resistance": '"0.4 ohm"', "voltage_limit": '"440 V"', "current_limit": '"80 A"',
                "saturation_flux_density": '"1.5 T"'}
    if spec.current_loop:
        required["current_loop_bandwidth"] = '"200 Hz"'
    for name, example in required.items():
        if getattr(spec, name) <= 0:
            raise ProblemError(source, f"magnet.{name}", "a normal-conducting magnet needs it (> 0)", f"add magnet.{name} = {example}")
    if problem.plant.nominal_gap is None:
        raise ProblemError(source, "plant.nominal_gap", "a normal-conducting magnet's inductance and back-EMF need the nominal gap",
                           'add nominal_gap = "10 mm" under [plant]')
    for name, why in (("loop.coil_time_constant", "the coil's lag is its own electrical state (magnet.inductance, magnet.resistance "
                                                 "and the current loop)"),
                      ("limits.coil_ampere_turns", "a normal-conducting magnet has no control coil: magnet.current_limit bounds its "
                                                   "whole current"),
                      ("limits.superconductor_ramp_rate", "a normal-conducting magnet has no superconducting coil: the chopper's "
                                                          "magnet.voltage_limit bounds its current's rate")):
        section, leaf = name.split(".")
        if problem.gives(name) or (name != "limits.coil_ampere_turns" and getattr(getattr(problem, section), leaf) > 0):
            raise ProblemError(source, name, f"not a key of a normal-conducting magnet: {why}", f"remove {name}")
    if problem.section("vehicle").magnets:  # the car's own magnets: count is how many of them lift (share the load)
        from ._layout import LayoutError, vehicle_layout

        try:
            lifting = vehicle_layout(problem).n_lifting
        except LayoutError:
            lifting = None  # the layout's own check (schema/vehicle.py) names what is wrong with it
        if lifting is not None and lifting != spec.count:
            raise ProblemError(source, "magnet.count", f"{spec.count} magnets share the load, but [[vehicle.magnets]] has "
                                                       f"{lifting} lifting ones (each magnet's coil and force are 1/count of the loop's)",
                               f"set magnet.count = {lifting}")
    coil = normal_conducting_coil(spec, problem.plant)
    if coil.voltage_limit <= coil.resistance * coil.current_limit:
        raise ProblemError(source, "magnet.voltage_limit", f"{coil.voltage_limit:.6g} V cannot drive the rated current "
                                                           f"{coil.current_limit:.6g} A through {coil.resistance:.6g} ohm",
                           "raise magnet.voltage_limit above R I_max, or lower magnet.current_limit")
    for name, value, limit, what in (("magnet.current_limit", coil.bias_current, spec.current_limit, "the operating point's current"),
                                     ("magnet.voltage_limit", coil.bias_voltage, spec.voltage_limit, "the voltage R I0 that holds it"),
                                     ("magnet.saturation_flux_density", coil.bias_flux_density, spec.saturation_flux_density,
                                      "the operating point's flux density")):
        if value >= limit:
            raise ProblemError(source, name, f"{what} {value:.6g} (SI) is not below the limit {limit:.6g}: the magnet cannot hold "
                                             "its load", f"raise {name}, or change magnet.turns or the plant's operating point")


@dataclass(frozen=True)
class NormalConductingCoil:
    """A normal-conducting magnet's coil and chopper at its operating point (SI; currents per turn, in amperes).

    The circuit is L(z) dI/dt = V - R I - I L'(z) dz/dt with L(z) = L0 z0 / z; the flux density of the ideal magnetic
    circuit is B = mu0 N I / (2 z). The loop's further parameters (:data:`~maglev_opt.model.closed_loop.MAGNET_LOOP_NAMES`)
    are :attr:`loop_parameters`.
    """

    turns: float
    resistance: float
    inductance: float  # L0 at the nominal gap [H]
    nominal_gap: float
    bias_current: float  # I0 [A]
    bias_flux_density: float  # B0 [T]
    voltage_limit: float
    current_limit: float
    saturation_flux_density: float
    current_bandwidth: float  # wc [rad/s]: the inner loop's, or the coil's own R / L0 without one
    current_loop: bool
    inductance_from: str  # "given" or "ideal magnetic circuit"

    @property
    def bias_voltage(self) -> float:
        """R I0: the voltage that holds the operating point's current."""
        return self.resistance * self.bias_current

    def inductance_at(self, gap: float) -> float:
        """L(z) = L0 z0 / z [H]."""
        return self.inductance * self.nominal_gap / gap

    @property
    def loop_parameters(self) -> tuple[float, float, float, float]:
        """(wc, R / N, L0 / N, B0 / I0): the voltage per ampere-turn and the flux density per ampere-turn."""
        return (self.current_bandwidth, self.resistance / self.turns, self.inductance / self.turns,
                self.bias_flux_density / (self.bias_current * self.turns))

    def to_dict(self) -> dict:
        return asdict(self) | {"bias_voltage": self.bias_voltage}


def normal_conducting_coil(spec: MagnetSpec, plant) -> NormalConductingCoil:
    """The coil of a normal-conducting ``[magnet]`` section at the operating point of ``plant`` (a
    :class:`~maglev_opt.problem.PlantSpec` with a nominal gap: :meth:`~maglev_opt.problem.PlantSpec.magnet_at_rest`).

    Without a given inductance, that of the ideal magnetic circuit whose force law has the operating point's constant:
    K = mu0 A / 4 (A one pole face, two gaps in series) and L = mu0 N^2 A / (2 z) = 2 K N^2 / z.
    """
    rest = plant.magnet_at_rest()
    if rest is None:
        raise ValueError("a normal-conducting magnet needs the plant's nominal gap")
    _, gap, ampere_turns, constant = rest
    N = spec.turns
    inductance = spec.inductance or 2.0 * constant / spec.count * N**2 / gap  # one of the count magnets' K
    wc = spec.current_loop_bandwidth if spec.current_loop else spec.resistance / inductance
    return NormalConductingCoil(
        turns=N, resistance=spec.resistance, inductance=inductance, nominal_gap=gap, bias_current=ampere_turns / N,
        bias_flux_density=MU0 * ampere_turns / (2.0 * gap), voltage_limit=spec.voltage_limit,
        current_limit=spec.current_limit, saturation_flux_density=spec.saturation_flux_density, current_bandwidth=wc,
        current_loop=spec.current_loop, inductance_from="given" if spec.inductance else "ideal magnetic circuit")


SECTIONS = {"magnet": MagnetSpec}
CHECKS = [_check_magnet]
