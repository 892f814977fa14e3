"""Problem-file sections of the tuner: [tune], [constraints] and [uncertainty]."""

from __future__ import annotations

import math
from dataclasses import dataclass

from .. import units as U
from ..problem import key

OBJECTIVES = ("peak_gap_gust", "ise_gust", "peak_coil_combined", "max_decay_rate")


@dataclass(frozen=True)
class TuneSpec:
    closed_form: bool = key(bool, False, doc="impose the worksheet's spec (cancellation, damping, bandwidth): the optimum is then the closed form")
    objective: str = key(str, "peak_gap_gust", choices=OBJECTIVES, doc="what the tuner minimizes (max_decay_rate maximizes)")
    parametrization: str = key(str, "double_zero", choices=("double_zero", "independent"),
                               doc="double_zero: Ka = 1/wz^2, Kv = 2/wz (the worksheet's structure); independent: Ka and Kv free")
    gain_range: float = key(U.DIMENSIONLESS, 20.0, minimum=1.5, maximum=1000.0, example="20",
                            doc="each tuned gain (and wz) stays within this factor of the closed form; a bound that binds is listed as active")
    starts: int = key(int, 8, minimum=1, maximum=64, doc="number of starts: the best distinct designs of a batched screen (the "
                      "closed form's neighbourhood and Halton points over the gain box), solved on a coarse delay model, their "
                      "distinct optima polished on the accurate one; the best verified point is the design")
    max_iterations: int = key(int, 100, minimum=1, maximum=100000, doc="SLSQP iteration limit per solve (a round of rows)")
    rounds: int = key(int, 6, minimum=1, maximum=50, doc="rounds per start: a peak the rows did not carry that breaks its bound at a "
                      "solution is added and the NLP re-solved from there")
    verify_tolerance: float = key(float, 0.01, positive=True, maximum=0.5,
                                  doc="limits within this relative distance of their bound are listed as active (satisfaction "
                                  "itself is strict, with each value's stated accuracy to spare)")


#: Keys of [tune] that the tuner on samples had and the tuner on peaks does not: each is refused with what replaced it.
RETIRED = {name: "no longer a key: the tuner reads the peaks of the exact responses (one row per peak, refined by "
                 "Newton's method), not samples on a grid"
           for name in ("time_step", "segment_steps", "segment_ratio", "window", "frequencies", "hessian")}


@dataclass(frozen=True)
class Constraints:
    gust_gap: float = key(U.LENGTH, 0.0, nonnegative=True, example='"0.004 in"', doc="peak gap error bound under the gust (0 = none)")
    descent_gap: float = key(U.LENGTH, 0.0, nonnegative=True, example='"0.05 in"', doc="peak gap error bound on the descent (0 = none)")
    step_gap: float = key(U.LENGTH, 0.0, nonnegative=True, example='"0.3 in"', doc="peak gap error bound for the step irregularity (0 = none)")
    combined_gap: float = key(U.LENGTH, 0.0, nonnegative=True, example='"0.3 in"', doc="peak gap error bound for all scenarios at once (0 = none)")
    coil_limit_scenarios: str = key(str, "all", choices=("all", "none"), doc="apply limits.coil_ampere_turns to every scenario, or to none")
    max_sensitivity: float = key(U.DIMENSIONLESS, 0.0, nonnegative=True, example="2.0", doc="Ms bound (0 = none)")
    phase_margin: float = key(U.ANGLE, 0.0, nonnegative=True, maximum=math.radians(90), example='"35 deg"', doc="phase margin bound (0 = none)")
    delay_margin: float = key(U.TIME, 0.0, nonnegative=True, example='"1 ms"', doc="delay margin beyond the modelled delay (0 = none)")
    gain_margin_upper: float = key(U.DIMENSIONLESS, 0.0, nonnegative=True, example="2.0", doc="upper gain margin bound, a factor > 1 (0 = none)")
    gain_margin_lower: float = key(U.DIMENSIONLESS, 0.0, nonnegative=True, maximum=1.0, example="0.5", doc="lower gain margin bound, a factor < 1 the loop gain may drop to (0 = none)")
    damping_min: float = key(U.DIMENSIONLESS, 0.0, nonnegative=True, maximum=1.0, example="0.3", doc="smallest closed-loop damping ratio (0 = none; an NLP row and checked on the poles)")
    decay_rate_min: float = key(U.ANGULAR_FREQUENCY, 0.0, nonnegative=True, example='"5 rad/s"', doc="smallest closed-loop decay rate -max Re(lambda)")


@dataclass(frozen=True)
class Uncertainty:
    mass_min: float = key(U.DIMENSIONLESS, 1.0, positive=True, example="0.8", doc="lightest model as a factor of plant.mass (at most 1: the box holds the nominal plant)")
    mass_max: float = key(U.DIMENSIONLESS, 1.0, positive=True, example="1.1", doc="heaviest model as a factor of plant.mass (at least 1)")
    stiffness: float = key(U.DIMENSIONLESS, 0.0, nonnegative=True, maximum=0.9, example="0.1", doc="relative +- tolerance on Kz")
    current_gain: float = key(U.DIMENSIONLESS, 0.0, nonnegative=True, maximum=0.9, example="0.1", doc="relative +- tolerance on KIc")
    coil_time_constant: float = key(U.DIMENSIONLESS, 0.0, nonnegative=True, maximum=0.9, example="0.2", doc="relative +- tolerance on the coil lag (certificates)")


SECTIONS = {"tune": TuneSpec, "constraints": Constraints, "uncertainty": Uncertainty}


def check_uncertainty(problem) -> None:
    """Every factor interval of the box contains 1, so the nominal plant is one of its models.

    ``tune`` always includes the nominal plant in its model set and ``certify``
    certifies the box: with a box that left out 1 (mass_min = 1.2) the two would
    describe different sets. The +- tolerances contain 1 by construction.
    """
    from ..errors import ProblemError

    u = problem.uncertainty
    if u.mass_min > 1.0:
        raise ProblemError(problem.source, "uncertainty.mass_min", f"must be at most 1 (a factor on plant.mass; the box holds the nominal plant), got {u.mass_min:g}",
                           "give mass_min <= 1, or change plant.mass to the lightest car and use factors above it")
    if u.mass_max < 1.0:
        raise ProblemError(problem.source, "uncertainty.mass_max", f"must be at least 1 (a factor on plant.mass; the box holds the nominal plant), got {u.mass_max:g}",
                           "give mass_max >= 1, or change plant.mass to the heaviest car and use factors below it")


CHECKS = (check_uncertainty,)
