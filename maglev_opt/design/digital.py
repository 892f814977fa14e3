"""From continuous gains to the digital law: Tustin with pre-warping, and the sampled loop's margins under it.

The continuous controller is Ic = Kf e + Kf Ki/s e with e formed from the measured gap, velocity and
acceleration; its only dynamic element is the integrator, so discretizing the design means
discretizing Ki/s. Tustin pre-warped at w0 maps s to (w0 / tan(w0 T/2)) (z - 1)/(z + 1): the
integrator's step becomes T' = 2 tan(w0 T/2) / w0 with a direct term T'/2, and its frequency
response is exact at w0 (the gain crossover of the continuous design). The proportional,
velocity and acceleration terms are static gains and carry over unchanged; what sampling costs is
therefore the hold, the computation delay and the anti-aliasing filter's phase, which the discrete
margins measure.

The limits of a digital design are :mod:`.sampled_check`'s; the controller made digital channel by channel is
:mod:`.digital_controller`; the other way to a discrete controller, gains tuned against the sampled loop itself,
is :mod:`.sampled_tuning`; its C is :mod:`maglev_opt.codegen`'s.
"""

from __future__ import annotations

import math

import numpy as np

from ..analysis.robustness import discrete_margins
from ..model.sampled import ChopperLaw, ControlLaw, SampledLoop, chopper_law
from ..problem import Problem


def tustin_law(gains, period: float, prewarp: float | None, coil_limit: float = math.inf, anti_windup: bool = True,
               chopper: ChopperLaw | None = None) -> ControlLaw:
    """The continuous gains [Ka, Kv, Ki, Kf] with the integrator by Tustin, pre-warped at ``prewarp`` rad/s (None: plain Tustin)."""
    Ka, Kv, Ki, Kf = (float(g) for g in gains)
    if prewarp is not None and not 0 < prewarp * period < math.pi:
        raise ValueError(f"pre-warping frequency {prewarp} rad/s is not below the Nyquist frequency {math.pi / period} rad/s")
    step = period if prewarp is None else 2.0 * math.tan(prewarp * period / 2.0) / prewarp
    return ControlLaw(Ka, Kv, Ki, Kf, Ki * step, Ki * step / 2.0, coil_limit, anti_windup, chopper)


def euler_law(gains, period: float, coil_limit: float = math.inf, anti_windup: bool = True, chopper: ChopperLaw | None = None) -> ControlLaw:
    """Gains used as digital gains directly: the integrator x3+ = x3 + Ki T e (no direct term).

    The form the directly tuned discrete design takes: its Ki is chosen against the sampled loop itself.
    """
    Ka, Kv, Ki, Kf = (float(g) for g in gains)
    return ControlLaw(Ka, Kv, Ki, Kf, Ki * period, 0.0, coil_limit, anti_windup, chopper)


def problem_chopper(problem: Problem) -> ChopperLaw | None:
    """The chopper of the problem's normal-conducting magnet, saturated at its current range and voltage (None: hybrid)."""
    from ..schema.magnet import normal_conducting_coil

    spec = problem.section("magnet")
    return chopper_law(normal_conducting_coil(spec, problem.plant)) if spec.normal_conducting else None


def digital_law(problem: Problem, gains, period: float, crossover: float | None, *, anti_windup: bool | None = None) -> ControlLaw:
    """The problem's digital law of ``gains``: Tustin pre-warped at the continuous ``crossover`` (plain Tustin when there
    is none below the Nyquist frequency), saturated at the coil limit (a normal-conducting magnet: at its chopper's
    current range and voltage), with ``controller.anti_windup`` (or ``anti_windup``)."""
    aw = problem.section("controller").anti_windup == "back_calculation" if anti_windup is None else anti_windup
    prewarp = crossover if crossover is not None and 0 < crossover * period < math.pi else None
    chopper = problem_chopper(problem)
    limit = problem.limits.coil_ampere_turns if chopper is None else math.inf
    return tustin_law(gains, period, prewarp, limit, aw, chopper)


def loop_margins(loop: SampledLoop, law: ControlLaw) -> tuple[dict, float, list]:
    """(margins of L(z) as ``Robustness.to_dict``, {} when unstable; spectral radius; eigenvalues, largest first) of
    ``loop`` closed by ``law`` (unsaturated)."""
    poles = loop.closed_loop(law).poles
    rho = float(np.max(np.abs(poles)))
    rob = discrete_margins(loop.loop_gain(law)).to_dict() if rho < 1 else {}
    eig = [{"re": float(p.real), "im": float(p.imag), "abs": float(abs(p))} for p in sorted(poles, key=lambda p: -abs(p))]
    return rob, rho, eig


def discretizations(problem: Problem, loop: SampledLoop, gains, law: ControlLaw) -> dict:
    """Pre-warped Tustin (``law``) next to plain Tustin and forward Euler of ``gains`` on the nominal sampled ``loop``."""
    out = {}
    for name, other in (("tustin_prewarped", law), ("tustin", digital_law(problem, gains, loop.period, None)),
                        ("euler", euler_law(gains, loop.period, law.coil_limit, law.anti_windup, law.chopper))):
        r, radius, _ = loop_margins(loop, other)
        out[name] = {"spectral_radius": radius, **r, "law": other.to_dict()}
    return out


__all__ = ["digital_law", "discretizations", "euler_law", "loop_margins", "tustin_law"]
