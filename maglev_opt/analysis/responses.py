"""Exact time and frequency responses of a closed loop (scipy matrix exponentials, no ODE solver).

Every scenario input is piecewise linear in time, so a first-order-hold step
through the augmented matrix exponential is exact at every sample, and the
response can be evaluated exactly at any instant. Peaks (:func:`peaks`, the
one implementation every caller uses) are found on the same grid and refined
by Newton's method on the exact derivative, so a peak between samples is not
missed. This path is independent of the CasADi
transcription the tuner uses; tests make each check the other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..linalg import balance, expm_balanced
from ..model.closed_loop import INPUT_NAMES, OUTPUT_NAMES, StateSpace


@dataclass(frozen=True)
class Scenario:
    """Piecewise-linear inputs: ``values[k]`` (one column per input) at ``times[k]``, linear in between."""

    name: str
    times: tuple[float, ...]
    values: tuple[tuple[float, ...], ...]
    description: str = ""
    # Other sign patterns of the same disturbances: a scenario's metric is the worst over itself and these.
    variants: tuple = ()

    @property
    def horizon(self) -> float:
        return self.times[-1]

    def input_at(self, t: float) -> np.ndarray:
        v = np.asarray(self.values)
        return np.array([np.interp(t, self.times, v[:, j]) for j in range(v.shape[1])])

    def extended(self, horizon: float) -> Scenario:
        """The same inputs held at their last value up to ``horizon``."""
        if horizon <= self.horizon:
            return self
        return Scenario(self.name, self.times + (horizon,), self.values + (self.values[-1],), self.description)

    @staticmethod
    def sum(name: str, parts: list[Scenario], description: str = "", signs=None) -> Scenario:
        """Superpose scenarios (each held after its own horizon, times its sign), on the union of their breakpoints."""
        horizon = max(p.horizon for p in parts)
        parts = [p.extended(horizon) for p in parts]
        signs = [1.0] * len(parts) if signs is None else list(signs)
        times = sorted({t for p in parts for t in p.times})
        values = [tuple(np.sum([s * p.input_at(t) for s, p in zip(signs, parts)], axis=0)) for t in times]
        return Scenario(name, tuple(times), tuple(values), description)

    @staticmethod
    def worst_sign_sum(name: str, parts: list[Scenario], description: str = "") -> Scenario:
        """The parts at once with every sign pattern (up to an overall sign: 2^(n-1) patterns).

        max over fixed signs s of max_t |sum s_i y_i(t)| = max_t sum |y_i(t)|: the worst pattern's
        peak is exactly the peak of the sum of absolute responses, for every output.
        """
        patterns = [(1.0,) + tuple(1.0 - 2.0 * ((k >> j) & 1) for j in range(len(parts) - 1))
                    for k in range(2 ** (len(parts) - 1))]
        sums = [Scenario.sum(name, parts, f"{description} (signs {' '.join('+-'[s < 0] for s in signs)})", signs)
                 for signs in patterns]
        first = sums[0]
        return Scenario(first.name, first.times, first.values, first.description, tuple(sums[1:]))


def worksheet_scenarios(problem) -> dict[str, Scenario]:
    """The gust, descent and step-irregularity scenarios of a problem, and their sum."""
    sc = problem.scenarios
    gust = Scenario("gust", (0.0, sc.gust.horizon), ((sc.gust.force, 0.0), (sc.gust.force, 0.0)),
                    "step disturbance force Fd")
    descent_times = (0.0, sc.descent.duration) + ((sc.descent.horizon,) if sc.descent.horizon > sc.descent.duration else ())
    descent_values = ((0.0, 0.0), (0.0, -sc.descent.drop)) + (((0.0, -sc.descent.drop),) if len(descent_times) == 3 else ())
    if sc.descent.horizon < sc.descent.duration:
        slope = -sc.descent.drop / sc.descent.duration
        descent_times = (0.0, sc.descent.horizon)
        descent_values = ((0.0, 0.0), (0.0, slope * sc.descent.horizon))
    descent = Scenario("descent", descent_times, descent_values, "guideway descending as a ramp, then level")
    step = Scenario("step", (0.0, sc.step.horizon), ((0.0, sc.step.height), (0.0, sc.step.height)),
                    "guideway step irregularity")
    combined = Scenario.worst_sign_sum("combined", [gust, descent, step], "gust, descent and step at once, worst signs")
    return {"gust": gust, "descent": descent, "step": step, "combined": combined}


def _augmented(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """[[A, B, 0], [0, 0, I], [0, 0, 0]]: its exponential propagates state, input and input slope."""
    n, m = B.shape
    M = np.zeros((n + 2 * m, n + 2 * m))
    M[:n, :n] = A
    M[:n, n:n + m] = B
    M[n:n + m, n + m:] = np.eye(m)
    return M


_expm = expm_balanced


@dataclass(frozen=True)
class Response:
    """Outputs on a time grid, plus exact evaluation at any instant."""

    system: StateSpace
    scenario: Scenario
    t: np.ndarray
    y: np.ndarray  # (len(t), n_outputs)
    _segment_states: tuple  # augmented state at the start of each segment
    _states: np.ndarray  # augmented state at every sample (for refining peaks)

    def output(self, name: str) -> np.ndarray:
        return self.y[:, self.system.output_names.index(name)]

    def exact(self, t: float) -> np.ndarray:
        """All outputs at time ``t``, from the segment's start by one matrix exponential."""
        return _exact_output(self.system, self.scenario, self._segment_states, t)

    def peak(self, name: str) -> tuple[float, float]:
        """(time, signed value) of the largest |output| over the scenario, by :func:`peaks` (exact, refined)."""
        return peaks(self.system, self.scenario, (name,))[name]

    def peaks(self, names) -> dict[str, tuple[float, float]]:
        """:meth:`peak` of every output in ``names`` at once: one set of step powers for all (a car's 64 module
        outputs cost what one does); each output's arithmetic is row by row, so each value is :meth:`peak`'s."""
        return peaks(self.system, self.scenario, tuple(names))


def _propagate(E: np.ndarray, z0: np.ndarray, count: int, block: int = 64) -> np.ndarray:
    """z_k = E^k z0 for k = 0..count-1, a block of powers at a time (Python loops over blocks, not samples)."""
    block = max(1, min(block, count))
    powers = np.empty((block,) + E.shape)
    powers[0] = np.eye(E.shape[0])
    for k in range(1, block):
        powers[k] = E @ powers[k - 1]
    jump = E @ powers[-1]
    out = np.empty((count, z0.size))
    z = z0
    for start in range(0, count, block):
        stop = min(start + block, count)
        out[start:stop] = powers[: stop - start] @ z
        z = jump @ z
    return out


def simulate(system: StateSpace, scenario: Scenario, samples_per_second: float = 2000.0, min_samples: int = 400) -> Response:
    """Exact response from rest; every breakpoint of the scenario is a sample."""
    n, m = system.B.shape
    M = _augmented(system.A, system.B)
    times = scenario.times
    total = max(min_samples, int(np.ceil(scenario.horizon * samples_per_second)))
    starts = _segment_starts(system, scenario)
    t_parts, z_parts = [], []
    for k in range(len(times) - 1):
        t0, t1 = times[k], times[k + 1]
        steps = max(1, int(round(total * (t1 - t0) / scenario.horizon)))
        E = _expm(M * ((t1 - t0) / steps))
        count = steps + (k == len(times) - 2)
        t_parts.append(t0 + (t1 - t0) * np.arange(count) / steps)
        z_parts.append(_propagate(E, starts[k], count))
    states = np.concatenate(z_parts)
    y = states[:, :n] @ system.C.T + states[:, n:n + m] @ system.D.T
    return Response(system, scenario, np.concatenate(t_parts), y, starts, states)


def _segment_starts(system: StateSpace, scenario: Scenario) -> tuple:
    """Augmented state (x, input, input slope) at the start of each segment of a piecewise-linear scenario, from rest.

    Each segment restarts from the exact state at its start (one exponential over the whole previous
    segment), not from the accumulated product of the sampling steps.
    """
    n = system.B.shape[0]
    M = _augmented(system.A, system.B)
    times, values = scenario.times, np.asarray(scenario.values, dtype=float)
    starts = []
    x = np.zeros(n)
    for k in range(len(times) - 1):
        t0, t1 = times[k], times[k + 1]
        slope = (values[k + 1] - values[k]) / (t1 - t0)
        starts.append(np.concatenate([x, values[k], slope]))
        x = (_expm(M * (t1 - t0)) @ starts[-1])[:n]
    return tuple(starts)


def _exact_output(system: StateSpace, scenario: Scenario, starts: tuple, t: float) -> np.ndarray:
    """All outputs at time ``t``, from its segment's start state (:func:`_segment_starts`) by one matrix exponential."""
    times = scenario.times
    k = min(int(np.searchsorted(times, t, side="right")) - 1, len(times) - 2)
    k = max(k, 0)
    n, m = system.B.shape
    z = _expm(_augmented(system.A, system.B) * (t - times[k])) @ starts[k]
    return system.C @ z[:n] + system.D @ z[n:n + m]


_BLOCK = 128  # samples per vectorised block: E^0..E^127 applied to each block's start state at once


#: Augmented loops larger than this refine a peak (and a passing step takes a lone step) with the exponential's action (``expm_multiply``), smaller ones
#: with the exponential (:meth:`ExactPeaks._advance`); both exact to double rounding (measured agreement 1e-14).
ACTION_ABOVE = 64


class ExactPeaks:
    """Exact peaks of piecewise-linear scenarios on one closed loop (build once per loop, reuse per scenario).

    The sampling is :func:`simulate`'s grid, but the samples come from powers of
    the one-step matrix exponential applied block-wise (numpy, no Python loop per
    sample), in balanced coordinates, and the peak between samples is refined by
    Newton's method on the exact derivative ``y' = C_aug M z`` inside the two
    sample intervals around the largest sample.
    """

    def __init__(self, system: StateSpace, outputs=None, samples_per_second: float = 2000.0, min_samples: int = 400):
        self.system = system
        self.outputs = tuple(outputs or system.output_names)
        self.n, self.m = system.B.shape
        M = _augmented(system.A, system.B)
        self.M, self.scale = balance(M)  # z_b = T^-1 z: exact, and expm needs far fewer squarings
        rows = [system.output_names.index(name) for name in self.outputs]
        C_aug = np.zeros((len(rows), M.shape[0]))
        C_aug[:, :self.n] = system.C[rows]
        C_aug[:, self.n:self.n + self.m] = system.D[rows]
        self.C_aug = C_aug * self.scale[None, :]
        self.samples_per_second = samples_per_second
        self.min_samples = min_samples
        self._powers: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def _block_powers(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(E^k for k < _BLOCK, C_aug E^k, E^_BLOCK) with E = exp(M h), cached per step length."""
        if h not in self._powers:
            E = scipy.linalg.expm(self.M * h)
            N = E.shape[0]
            powers = np.empty((_BLOCK, N, N))
            powers[0] = np.eye(N)
            for k in range(1, _BLOCK):
                powers[k] = E @ powers[k - 1]
            self._powers[h] = (powers, np.einsum("pn,knj->kpj", self.C_aug, powers), E @ powers[-1])
        return self._powers[h]

    def _advance(self, z: np.ndarray, s: float) -> np.ndarray:
        """exp(M s) z: the matrix exponential's action alone on a car-sized loop (no exponential of the matrix is
        formed), the exponential itself on a module-sized one, where it is cheaper (measured: 11 ms against 160 ms at
        the Transrapid car's 218 augmented states, 1.0 ms against 0.23 ms at a module loop's 11)."""
        if self.M.shape[0] > ACTION_ABOVE:
            from scipy.sparse.linalg import expm_multiply  # only cars reach here: a module loop's commands skip its import

            return expm_multiply(self.M * s, z)
        return scipy.linalg.expm(self.M * s) @ z

    def peaks(self, scenario: Scenario) -> dict[str, tuple[float, float]]:
        """Output name -> (time, signed value) of its largest |value| over the scenario."""
        times, values = scenario.times, np.asarray(scenario.values, dtype=float)
        total = max(self.min_samples, int(np.ceil(scenario.horizon * self.samples_per_second)))
        x = np.zeros(self.n)  # physical coordinates
        best = [(-1.0, 0.0, 0.0, None, 0.0, 0.0)] * len(self.outputs)  # (|y|, y, t, z_b, bracket lo, bracket hi)
        for k in range(len(times) - 1):
            t0, t1 = times[k], times[k + 1]
            steps = max(1, int(round(total * (t1 - t0) / scenario.horizon)))
            h = (t1 - t0) / steps
            slope = (values[k + 1] - values[k]) / (t1 - t0)
            z0 = np.concatenate([x, values[k], slope]) / self.scale
            powers, CP, E_block = self._block_powers(h)
            n_samples = steps + 1  # both ends of the segment
            n_blocks = -(-n_samples // _BLOCK)
            starts = np.empty((n_blocks, z0.size))
            z = z0
            for b in range(n_blocks):
                starts[b] = z
                z = E_block @ z
            Y = np.einsum("kpj,bj->bkp", CP, starts).reshape(n_blocks * _BLOCK, -1)[:n_samples]
            for i in range(Y.shape[1]):
                j = int(np.argmax(np.abs(Y[:, i])))
                if abs(Y[j, i]) > best[i][0]:
                    zj = powers[j % _BLOCK] @ starts[j // _BLOCK]
                    best[i] = (abs(Y[j, i]), float(Y[j, i]), t0 + j * h, zj, max(t0, t0 + (j - 1) * h), min(t1, t0 + (j + 1) * h))
            x = (powers[steps % _BLOCK] @ starts[steps // _BLOCK] * self.scale)[:self.n]
        return {name: self._refine(i, best[i]) for i, name in enumerate(self.outputs)}

    def _refine(self, i: int, best) -> tuple[float, float]:
        """Newton on y'(t) = 0 from the best sample, inside its two neighbouring intervals."""
        size, value, t, z, lo, hi = best
        if z is None or hi <= lo:
            return float(t), float(value)
        c = self.C_aug[i]
        cM, cMM = c @ self.M, c @ self.M @ self.M
        s = 0.0
        for _ in range(4):
            zs = self._advance(z, s) if s else z
            d1, d2 = cM @ zs, cMM @ zs
            if d2 == 0 or not math.isfinite(d1 / d2):
                break
            s_new = min(max(s - d1 / d2, lo - t), hi - t)
            if abs(s_new - s) <= 1e-13 * max(1.0, abs(t)):
                s = s_new
                break
            s = s_new
        refined = float(c @ self._advance(z, s))
        if abs(refined) > size:
            return float(t + s), refined
        return float(t), float(value)


def peaks(system: StateSpace, scenario: Scenario, outputs=None) -> dict[str, tuple[float, float]]:
    """Output name -> (time, signed value) of the largest |output| over ``scenario`` (all outputs by default).

    The one exact peak of the tool: the tuner's check, the reports, the sweep and
    the vehicle all read peaks from here. For many scenarios on one loop build
    :class:`ExactPeaks` once instead.
    """
    return ExactPeaks(system, outputs).peaks(scenario)


#: The outputs whose peaks :func:`scenario_metrics` reports.
METRIC_OUTPUTS = ("gap_error", "coil_ampere_turns", "sc_ampere_turns", "acceleration", "sc_ramp_rate")


def scenario_metrics(response: Response, end_of_ramp: float | None = None) -> dict:
    """Peak gap error, peak control-coil ampere-turns (with times) and final values, in SI."""
    return exact_metrics(ExactPeaks(response.system, METRIC_OUTPUTS), response.scenario, end_of_ramp)


def exact_metrics(finder: ExactPeaks, scenario: Scenario, end_of_ramp: float | None = None) -> dict:
    """:func:`scenario_metrics` of ``scenario`` on the loop of ``finder`` (an :class:`ExactPeaks` of METRIC_OUTPUTS),
    without sampling a response for plots: one finder serves every scenario of a loop (its step powers are shared)."""
    if finder.outputs != METRIC_OUTPUTS:
        raise ValueError(f"exact_metrics needs an ExactPeaks of {METRIC_OUTPUTS}, not {finder.outputs}")
    found = finder.peaks(scenario)
    (t_gap, gap), (t_coil, coil), (t_sc, sc), (t_acc, acc), (t_ramp, ramp) = found.values()
    starts = _segment_starts(finder.system, scenario)
    final = _exact_output(finder.system, scenario, starts, scenario.horizon)
    metrics = {
        "peak_gap_error": abs(gap),
        "peak_gap_error_signed": gap,
        "peak_gap_error_time": t_gap,
        "peak_coil_current": abs(coil),
        "peak_coil_current_time": t_coil,
        "peak_sc_current": abs(sc),
        "peak_sc_current_time": t_sc,
        "peak_acceleration": abs(acc),
        "peak_sc_ramp_rate": abs(ramp),
        "peak_sc_ramp_rate_time": t_ramp,
        "final_gap_error": float(final[0]),
        "horizon": scenario.horizon,
    }
    if end_of_ramp is not None:
        metrics["gap_error_at_end_of_descent"] = float(_exact_output(finder.system, scenario, starts, end_of_ramp)[0])
    return metrics


SCENARIO_UNITS = {
    "peak_gap_error": "m", "peak_gap_error_signed": "m", "peak_gap_error_time": "s",
    "peak_coil_current": "A", "peak_coil_current_time": "s", "peak_sc_current": "A",
    "peak_sc_current_time": "s", "peak_acceleration": "m/s^2", "final_gap_error": "m",
    "horizon": "s", "gap_error_at_end_of_descent": "m", "peak_sc_ramp_rate": "A/s", "peak_sc_ramp_rate_time": "s",
    **{f"{k}_signs": "text" for k in ("peak_gap_error", "peak_coil_current", "peak_sc_current", "peak_acceleration", "peak_sc_ramp_rate")},
}

#: Peak metrics and their companions: a scenario with sign variants reports each peak from its own worst pattern.
_PEAKS = {"peak_gap_error": ("peak_gap_error_signed", "peak_gap_error_time"), "peak_coil_current": ("peak_coil_current_time",),
          "peak_sc_current": ("peak_sc_current_time",), "peak_acceleration": (), "peak_sc_ramp_rate": ("peak_sc_ramp_rate_time",)}


def worst_of(metrics: list[dict], patterns: list[str]) -> dict:
    """Per peak quantity, the worst of several sign patterns' metrics, with that pattern named (``<peak>_signs``)."""
    out = dict(metrics[0])
    for key, companions in _PEAKS.items():
        k = max(range(len(metrics)), key=lambda j: metrics[j][key])
        out[key] = metrics[k][key]
        out.update({c: metrics[k][c] for c in companions})
        out[f"{key}_signs"] = patterns[k]
    return out


__all__ = ["Scenario", "Response", "simulate", "scenario_metrics", "exact_metrics", "METRIC_OUTPUTS", "worst_of", "peaks",
           "ExactPeaks", "worksheet_scenarios", "INPUT_NAMES", "OUTPUT_NAMES", "SCENARIO_UNITS"]
