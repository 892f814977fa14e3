"""A guideway step passing under the moving car: module i meets it at t_i = (X_front - X_i) / V, computed exactly.

The input is piecewise constant with a jump at every arrival time, which the
piecewise-linear scenarios of :mod:`maglev_opt.analysis.responses` cannot hold
(their inputs are continuous after t = 0). Between samples the state is
propagated by the exact exponential of [[A, B u], [0, 0]]; every arrival time is
a sample, so no sample interval spans a jump, and each peak is refined on a 64
times finer exact grid around its largest sample.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..analysis.responses import ACTION_ABOVE
from ..linalg import balance, expm_balanced
from ..model.closed_loop import StateSpace


@dataclass(frozen=True)
class PassingStep:
    """Sampled exact response to a step met by each module at its own time (SI)."""

    system: StateSpace
    arrival: np.ndarray  # (n_modules,) time module i meets the step
    heights: np.ndarray  # (n_modules,) the step along module i's magnet axis
    t: np.ndarray
    y: np.ndarray = field(repr=False)
    x: np.ndarray = field(repr=False)

    def _input(self, t: float) -> np.ndarray:
        u = np.zeros(self.system.B.shape[1])
        for column, ti, h in zip(self._rail_columns, self.arrival, self.heights):
            if t >= ti:
                u[column] += h
        return u

    @cached_property
    def _rail_columns(self) -> list[int]:
        # the input column of each module's rail g_i (a lookup by name per sample cost seconds on a 32-magnet car)
        names = self.system.input_names
        return [names.index(f"g{i + 1}") for i in range(len(self.arrival))]

    def peak(self, name: str) -> tuple[float, float]:
        """(time, signed value) of the largest |output|, refined between the samples around the largest one."""
        return self._peak(name, {})

    def peaks(self, names) -> dict[str, tuple[float, float]]:
        """:meth:`peak` of every output in ``names``: intervals of the same length share their fine step (the same
        matrices, so each value is :meth:`peak`'s)."""
        fine: dict = {}
        return {name: self._peak(name, fine) for name in names}

    def _peak(self, name: str, fine: dict) -> tuple[float, float]:
        k = self.system.output_names.index(name)
        j = int(np.argmax(np.abs(self.y[:, k])))
        best_t, best_v = float(self.t[j]), float(self.y[j, k])
        for lo in (j - 1, j):
            if lo < 0 or lo + 1 >= len(self.t):
                continue
            t0, t1 = self.t[lo], self.t[lo + 1]
            u = self._input(t0)  # constant on [t0, t1): every jump is a sample
            h = float(t1 - t0)  # keyed by its exact value: an interval's fine step is the same whoever asks first
            if h not in fine:
                fine[h] = _Step(self.system, h / 64)
            step = fine[h]
            forced, x = step.G @ u, self.x[lo]
            c, d = self.system.C[k], float(self.system.D[k] @ u)
            for s in range(1, 64):  # the 63 fine samples inside the interval: x <- Phi_f x + G_f u
                x = step.Phi @ x + forced
                v = float(c @ x) + d
                if abs(v) > abs(best_v):
                    best_t, best_v = float(t0 + s * (t1 - t0) / 64), v
        return best_t, best_v


def _action(system: StateSpace, u: np.ndarray, h: float, x: np.ndarray) -> np.ndarray:
    """x(t + h) from x(t) under the constant input u: exp([[A, B u], [0, 0]] h) [x; 1], the action alone."""
    from scipy.sparse.linalg import expm_multiply  # only cars reach here

    n = system.A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = system.A, system.B @ u
    balanced, scale = balance(M * h)  # as _Step's exponential: in balanced coordinates, mapped back exactly
    return (scale * expm_multiply(balanced, np.append(x, 1.0) / scale))[:n]


#: Samples advanced per matrix product in :func:`passing_step`: x_{k+j} = Phi^j x_k + S_j u for j = 1..BLOCK at once.
#: 32 keeps the powers' rounding at a few ulps of the step-by-step product and the Python loop to one pass per 32 samples.
BLOCK = 32


class _Step:
    """The exact step of length h for every constant input at once: exp([[A, B], [0, 0]] h) = [[Phi, G], [0, I]], so
    x(t + h) = Phi x(t) + G u; and its powers, Phi^j and S_j = sum_{i<j} Phi^i G (j samples of the same input),
    extended as far as a run of samples needs them. One exponential per step length, whatever the inputs (a car meets
    the step at 32 magnets: 33 inputs, one exponential)."""

    def __init__(self, system: StateSpace, h: float):
        n, m = system.B.shape
        M = np.zeros((n + m, n + m))
        M[:n, :n], M[:n, n:] = system.A, system.B
        # balanced: the inputs' columns and the states differ by orders of magnitude, and the plain exponential of the
        # augmented matrix lost 7 digits on the Transrapid car (mirror modules 2e-7 apart, a still magnet's coil 3e-4 A)
        F = expm_balanced(M * h)
        self.Phi, self.G = F[:n, :n], F[:n, n:]
        self.powers, self.sums = [self.Phi], [self.G]

    def upto(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """(Phi^j, S_j) for j = 1..count, stacked."""
        while len(self.powers) < count:
            self.sums.append(self.Phi @ self.sums[-1] + self.G)
            self.powers.append(self.Phi @ self.powers[-1])
        return np.array(self.powers[:count]), np.array(self.sums[:count])


def passing_step(system: StateSpace, arrival: np.ndarray, heights: np.ndarray, horizon: float,
                 samples_per_second: float = 20000.0) -> PassingStep:
    """Exact response from rest to g_i(t) = heights[i] for t >= arrival[i] (inputs named g1..gn), sampled.

    Parameters
    ----------
    system
        The vehicle loop (Hurwitz or not: the response is exact either way).
    arrival, heights
        When module i meets the step, and its height along that module's magnet axis.
    horizon
        Last sample time.
    samples_per_second
        Uniform sample rate; the arrival times are added as samples.

    The samples are the exact discretization x_{k+1} = Phi(h_k) x_k + G(h_k) u_k of the piecewise-constant input
    (:class:`_Step`), taken :data:`BLOCK` samples at a time wherever u and h stay the same (everywhere but at the
    arrivals): a state-space recursion in matrix products, not a Python step per sample.
    """
    arrival = np.asarray(arrival, dtype=float)
    heights = np.asarray(heights, dtype=float)
    uniform = np.linspace(0.0, horizon, int(np.ceil(horizon * samples_per_second)) + 1)
    t = np.unique(np.concatenate([uniform, arrival[arrival <= horizon]]))
    n = system.A.shape[0]
    x = np.zeros((len(t), n))
    out = PassingStep(system, arrival, heights, t, np.zeros((len(t), system.C.shape[0])), x)
    # Every sample's input (right-continuous: a module meets the step at its arrival sample).
    U = np.zeros((len(t), system.B.shape[1]))
    for column, ti, h in zip(out._rail_columns, arrival, heights):
        U[t >= ti, column] += h
    steps = np.diff(t)
    # Runs of samples k..k+m-1 that share the input u_k and the step h_k (to 1 ps, as the per-sample cache keyed it).
    h_key = np.round(steps * 1e12)
    change = np.any(U[1:len(steps)] != U[:len(steps) - 1], axis=1) | (h_key[1:] != h_key[:-1])
    starts = np.flatnonzero(np.concatenate([[True], change])) if len(steps) else np.array([], int)
    ends = np.append(starts[1:], len(steps))
    cache: dict = {}
    for k0, k1 in zip(starts, ends):  # samples k0 .. k1 - 1 step with (U[k0], steps[k0]) to k0 + 1 .. k1
        key = h_key[k0]
        if k1 - k0 == 1 and key not in cache and n + 1 > ACTION_ABOVE:
            # One sample of its own length (the two beside an arrival): the exponential's action on that one state,
            # not the exponential (a 32-magnet car has 64 such steps: seconds of exponentials of 184 states).
            x[k0 + 1] = _action(system, U[k0], float(steps[k0]), x[k0])
            continue
        if key not in cache:
            cache[key] = _Step(system, float(steps[k0]))
        powers, sums = cache[key].upto(min(BLOCK, k1 - k0))
        forced = sums @ U[k0]  # (j, n): the input's part after j samples
        k = k0
        while k < k1:
            m = min(BLOCK, k1 - k)
            x[k + 1:k + 1 + m] = powers[:m] @ x[k] + forced[:m]
            k += m
    out.y[:] = x @ system.C.T + U @ system.D.T
    return out
