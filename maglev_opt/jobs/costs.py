"""Cost estimates of a problem's simulations, checked against documented caps before any of them starts.

Every key in range can still combine into a run that never ends or cannot fit in
memory (a 1 ms Monte Carlo step is fine, a 10 ns one is 5e8 steps). Each estimate
here counts what the simulation itself will allocate or loop over, from the same
parameters it will use, so a refused problem is refused in one line before any
work, and an accepted one finishes. The caps are in the README ("Cost caps").
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass

from ..errors import ProblemError

#: Samples of the exact responses of one design (all scenarios together); each sample holds the loop's
#: states, inputs and outputs (about 190 bytes measured on the worksheet loop), so 2e6 is under 0.4 GB.
RESPONSE_SAMPLES_CAP = 2_000_000
#: Steps of one Monte Carlo realization (a Python loop over steps) and steps times realizations.
MONTE_CARLO_STEPS_CAP = 200_000
MONTE_CARLO_WORK_CAP = 40_000_000


@dataclass(frozen=True)
class Cost:
    """One estimate: what is counted, how many, the cap, and the key that drives it (for the message)."""

    what: str
    count: float
    cap: float
    key: str
    fix: str

    @property
    def ok(self) -> bool:
        return self.count <= self.cap


def _response_rate() -> tuple[float, int]:
    """(samples per second, minimum samples) of :func:`maglev_opt.analysis.responses.simulate`, read from it."""
    from ..analysis.responses import simulate

    params = inspect.signature(simulate).parameters
    return params["samples_per_second"].default, params["min_samples"].default


def response_samples(horizons: dict[str, float]) -> int:
    """Samples :func:`simulate` takes for scenarios of these horizons at its default rate, both ends included.

    Exact up to the rounding of each piecewise-linear segment's share (one sample per segment).
    """
    rate, minimum = _response_rate()
    return sum(max(minimum, math.ceil(h * rate)) + 1 for h in horizons.values())


def estimates(problem) -> list[Cost]:
    """Every simulation's cost estimate for ``problem`` (the study of ``maglev-opt run``, which covers each command)."""
    sc = problem.scenarios
    horizons = {"scenarios.gust.horizon": sc.gust.horizon, "scenarios.descent.horizon": sc.descent.horizon,
                "scenarios.step.horizon": sc.step.horizon}
    combined = max(horizons.values())  # the sum of the scenarios runs to the longest horizon
    longest = max(horizons, key=horizons.get)
    costs = [Cost("samples of the exact responses of one design", response_samples({**horizons, "combined": combined}),
                  RESPONSE_SAMPLES_CAP, longest, f"shorten {longest} (2000 samples per second of every scenario)")]
    veh = problem.vehicle
    # Counted at simulate()'s default rate: an upper bound, the vehicle study samples at a quarter of it.
    costs.append(Cost("samples of the vehicle responses of one design", response_samples(
        {"gust": veh.horizon, "descent": min(sc.descent.duration, sc.descent.horizon), "lateral_gust": veh.horizon}),
        RESPONSE_SAMPLES_CAP, "vehicle.horizon", "shorten vehicle.horizon"))
    ride = problem.ride
    steps = round(ride.monte_carlo_duration / ride.monte_carlo_step)
    costs.append(Cost("Monte Carlo steps per realization", steps, MONTE_CARLO_STEPS_CAP, "ride.monte_carlo_step",
                      "give a larger ride.monte_carlo_step or a shorter ride.monte_carlo_duration"))
    costs.append(Cost("Monte Carlo steps times realizations", steps * ride.monte_carlo_runs, MONTE_CARLO_WORK_CAP,
                      "ride.monte_carlo_runs", "give fewer ride.monte_carlo_runs or fewer steps per realization"))
    return costs


def check_costs(problem) -> None:
    """Refuse a problem whose simulations would exceed a cap, naming the key that drives the cost.

    Raises
    ------
    ProblemError
        For the first estimate over its cap.
    """
    for cost in estimates(problem):
        if not cost.ok:
            raise ProblemError(problem.source, cost.key, f"{cost.count:.3g} {cost.what} exceed the cap of {cost.cap:.3g}",
                               cost.fix)
