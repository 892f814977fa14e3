"""The worksheet's closed-form design (section 2.3-2.4): cancel the stable pole, place a double zero."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import ClassVar

import numpy as np

from ..errors import DesignFailure
from ..results import si, units_of


@dataclass(frozen=True)
class Gains:
    """Controller gains in SI: Ka [s^2], Kv [s], Ki [1/s], Kf [A/m]."""

    Ka: float = si("s^2")
    Kv: float = si("s")
    Ki: float = si("1/s")
    Kf: float = si("A/m")
    #: SI unit of every gain and of the derived frequencies ``to_dict`` adds.
    UNITS: ClassVar[dict[str, str]]

    @property
    def vector(self) -> list[float]:
        """The closed loop's ``gains`` input: [Ka, Kv, Ki, Kf]."""
        return [self.Ka, self.Kv, self.Ki, self.Kf]

    @property
    def omega_z(self) -> float | None:
        """Double-zero location when Ka, Kv have the worksheet's (1 + s/wz)^2 structure, else None."""
        if self.Kv == 0:  # no derivative action: no zero to place
            return None
        wz = 2.0 / self.Kv
        return wz if math.isclose(self.Ka * wz * wz, 1.0, rel_tol=1e-9) else None

    def to_dict(self, omega_ol: float | None = None) -> dict:
        d = asdict(self)
        d["omega_z"] = self.omega_z
        if omega_ol is not None:
            d["omega_ol"] = omega_ol
        return d

    @classmethod
    def from_zero(cls, omega_z: float, Ki: float, Kf: float) -> Gains:
        """Gains with the worksheet's double zero (1 + s/wz)^2: Ka = 1/wz^2, Kv = 2/wz."""
        return cls(1.0 / omega_z**2, 2.0 / omega_z, Ki, Kf)


Gains.UNITS = units_of(Gains) | {"omega_z": "rad/s", "omega_ol": "rad/s"}


@dataclass(frozen=True)
class AnalyticDesign:
    gains: Gains
    omega_ol: float
    omega_z: float
    damping: float
    bandwidth: float
    #: A normal-conducting magnet's design: its current's bandwidth wc and the fourth closed-loop pole -p4 it places
    #: beside the worksheet's three (None for the hybrid magnet).
    current_bandwidth: float | None = None
    fourth_pole: float | None = None


def closed_form_design(mass: float, stiffness: float, current_gain: float, damping: float, bandwidth: float,
                       current_bandwidth: float | None = None) -> AnalyticDesign:
    """Closed-form gains for closed-loop poles (s + wOL)(s^2 + 2 zeta wCL s + wCL^2).

    With ``current_bandwidth`` (a normal-conducting magnet's wc), :func:`normal_conducting_closed_form`: the same
    three poles and a fourth, on the loop whose current lags the command.

    Parameters
    ----------
    mass, stiffness, current_gain
        m [kg], Kz [N/m], KIc [N/A].
    damping, bandwidth
        zeta and wCL [rad/s].

    Raises
    ------
    DesignFailure
        When the specification admits no positive Kf (the double zero would sit
        below the bandwidth, wz <= wCL), or the plant is not unstable (Kz <= 0).
    """
    if current_bandwidth is not None:
        return normal_conducting_closed_form(mass, stiffness, current_gain, damping, bandwidth, current_bandwidth)
    if stiffness <= 0:
        raise DesignFailure(f"no closed-form design: the plant is not open-loop unstable (net stiffness {stiffness:.6g} N/m <= 0, "
                            "passive springs outweigh the magnet), and the closed form cancels its stable pole sqrt(Kz/m)")
    omega_ol = math.sqrt(stiffness / mass)
    r = omega_ol / bandwidth
    omega_z = bandwidth * (1.0 + math.sqrt(1.0 + r * (2.0 * damping + r))) / (2.0 * damping + r)
    denominator = 1.0 - (bandwidth / omega_z) ** 2
    if denominator <= 0:
        raise DesignFailure(
            f"no closed-form design: the double zero wz = {omega_z:.6g} rad/s is not above the bandwidth "
            f"{bandwidth:.6g} rad/s (damping {damping:g} too high for this plant)"
        )
    Kf = mass * bandwidth**2 / (current_gain * denominator)
    return AnalyticDesign(Gains.from_zero(float(omega_z), float(omega_ol), float(Kf)), float(omega_ol), float(omega_z), damping, bandwidth)


def closed_form_of(model, damping: float, bandwidth: float, plant=None) -> AnalyticDesign:
    """:func:`closed_form_design` of a loop model's magnet (a :class:`~maglev_opt.model.loop_model.LoopModel`; its
    current's bandwidth for a normal-conducting one) at ``plant`` (an operating point; default the model's)."""
    p = plant or model.plant
    return closed_form_design(p.mass, p.stiffness, p.current_gain, damping, bandwidth, model.current_bandwidth)


def normal_conducting_closed_form(mass: float, stiffness: float, current_gain: float, damping: float, bandwidth: float,
                                  current_bandwidth: float) -> AnalyticDesign:
    """The worksheet's design on a normal-conducting magnet: its double zero (Ka = 1/wz^2, Kv = 2/wz), the poles
    (s + wOL)(s^2 + 2 zeta wCL s + wCL^2) and a fourth, -p4, that the current's lag adds.

    The loop (``model/closed_loop.py``: the flux state phi' = wc (Ic - dI), m a = KIc phi) has the characteristic
    polynomial s^4 + wc s^3 - wc wOL^2 s + k (u s + 1)^2 (s + Ki), k = wc Kf KIc / m, u = 1 / wz. Equal to
    Q(s)(s + p4), Q = s^3 + q2 s^2 + q1 s + q0 the worksheet's target, coefficient by coefficient:

        wc + k u^2 = q2 + p4,  k (2u + Ki u^2) = q1 + q2 p4,  k (1 + 2 Ki u) - wc wOL^2 = q0 + q1 p4,  k Ki = q0 p4.

    The first two and the last give p4 = (q1 u - 2 (q2 - wc)) / (2 + q0 u^3 - q2 u); the third is then a quintic in u,
    whose roots are found by numpy. The root taken has every gain positive; of several, the one nearest the hybrid's
    1 / wz (to which the design tends as wc grows: the fourth pole runs off to -wc), or the smallest u where the hybrid
    has no closed form of its own.

    Raises
    ------
    DesignFailure
        When no root gives positive gains and a stable fourth pole (the current's bandwidth too low for the spec).
    """
    if stiffness <= 0:
        raise DesignFailure(f"no closed-form design: the plant is not open-loop unstable (net stiffness {stiffness:.6g} N/m <= 0)")
    P = np.polynomial.polynomial
    w, wol, Om, z = current_bandwidth, math.sqrt(stiffness / mass), bandwidth, damping
    q2, q1, q0 = wol + 2 * z * Om, Om**2 + 2 * z * Om * wol, wol * Om**2
    n = np.array([-2 * (q2 - w), q1])  # p4 = n(u) / d(u), low powers first
    d = np.array([2.0, -q2, 0.0, q0])
    # (q2 - wc + p4) / u^2 + 2 q0 p4 u - q0 - q1 p4 - wc wOL^2 = 0, times u^2 d(u):
    quintic = P.polyadd(P.polyadd(P.polymul([0, 0, -(w * wol**2 + q0)], d), P.polymul([q2 - w], d)),
                        P.polyadd(n, P.polysub(P.polymul([0, 0, 0, 2 * q0], n), P.polymul([0, 0, q1], n))))
    try:  # only to choose among several roots: the one nearest the hybrid's design, where the hybrid has one
        hybrid_wz = closed_form_design(mass, stiffness, current_gain, damping, bandwidth).omega_z
    except DesignFailure:
        hybrid_wz = None
    candidates = []
    for u in P.polyroots(quintic):
        if abs(u.imag) > 1e-9 * abs(u) or u.real <= 0:
            continue
        u = float(u.real)
        p4 = float(P.polyval(u, n) / P.polyval(u, d))
        k = (q2 + p4 - w) / u**2
        if not (p4 > 0 and k > 0):
            continue
        ki = q0 * p4 / k
        kf = k * mass / (w * current_gain)
        candidates.append((abs(math.log(u * hybrid_wz)) if hybrid_wz else 0.0, u, ki, kf, p4))
    if not candidates:
        raise DesignFailure(f"no closed-form design: no pole placement with positive gains and a stable fourth pole for the "
                            f"current's bandwidth {w:.6g} rad/s (too slow for the {bandwidth:.6g} rad/s loop: raise "
                            "magnet.current_loop_bandwidth)")
    _, u, ki, kf, p4 = min(candidates)
    return AnalyticDesign(Gains.from_zero(1.0 / u, ki, kf), wol, 1.0 / u, damping, bandwidth, w, p4)

