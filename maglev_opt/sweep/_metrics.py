"""Per-design figures fast enough for thousands of points: exact scenario peaks, Ms, margins, bandwidth."""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
import scipy.optimize

from ..analysis.responses import Scenario, _augmented
from ..model.closed_loop import StateSpace

#: Closed-loop outputs whose peaks a sweep records, with the column stem each gets.
PEAK_OUTPUTS = {"gap_error": "peak_gap_error", "coil_ampere_turns": "peak_coil_current"}

_BLOCK = 128  # samples per vectorised block: E^0..E^127 applied to each block's start state at once


class ScenarioPeaks:
    """Exact peaks of piecewise-linear scenarios on one closed loop.

    The sampling matches :func:`maglev_opt.analysis.responses.simulate` (same
    grid), but the samples come from powers of the one-step matrix exponential
    applied block-wise with numpy instead of a Python loop per sample, and the
    peak between samples is refined by Newton's method on the exact derivative
    ``y' = C_aug M z`` rather than by a bounded scalar search.
    """

    def __init__(self, system: StateSpace, samples_per_second: float = 2000.0, min_samples: int = 400):
        self.system = system
        self.n, self.m = system.B.shape
        M = _augmented(system.A, system.B)
        # The loop's entries span ~15 decades (Kf ~ 1e7 A/m, Pade poles ~ 1e4 rad/s), which makes
        # expm slow and inaccurate. A power-of-two diagonal similarity is exact in floating
        # point: expm(M) = T expm(T^-1 M T) T^-1, so we work in balanced coordinates z_b = T^-1 z.
        _, (self.scale, _) = scipy.linalg.matrix_balance(M, permute=False, separate=True)
        self.M = M * (1.0 / self.scale)[:, None] * self.scale[None, :]
        rows = [system.output_names.index(name) for name in PEAK_OUTPUTS]
        N = M.shape[0]
        C_aug = np.zeros((len(rows), N))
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

    def peaks(self, scenario: Scenario) -> dict[str, float]:
        """Largest |output| over the scenario for each of PEAK_OUTPUTS, keyed by its column stem."""
        times, values = scenario.times, np.asarray(scenario.values, dtype=float)
        total = max(self.min_samples, int(np.ceil(scenario.horizon * self.samples_per_second)))
        x = np.zeros(self.n)  # physical coordinates
        best = [(-1.0, 0.0, None, 0.0, 0.0)] * len(PEAK_OUTPUTS)  # (|y|, t, z_b, bracket lo, bracket hi)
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
                    best[i] = (abs(Y[j, i]), t0 + j * h, zj, max(t0, t0 + (j - 1) * h), min(t1, t0 + (j + 1) * h))
            x = (powers[steps % _BLOCK] @ starts[steps // _BLOCK] * self.scale)[:self.n]
        return {stem: self._refine(i, best[i]) for i, stem in enumerate(PEAK_OUTPUTS.values())}

    def _refine(self, i: int, best) -> float:
        """Newton on y'(t) = 0 from the best sample, inside its two neighbouring intervals."""
        value, t, z, lo, hi = best
        if z is None or hi <= lo:
            return float(value)
        c = self.C_aug[i]
        cM, cMM = c @ self.M, c @ self.M @ self.M
        s = 0.0
        for _ in range(4):
            zs = scipy.linalg.expm(self.M * s) @ z if s else z
            d1, d2 = cM @ zs, cMM @ zs
            if d2 == 0 or not math.isfinite(d1 / d2):
                break
            s_new = min(max(s - d1 / d2, lo - t), hi - t)
            if abs(s_new - s) <= 1e-13 * max(1.0, abs(t)):
                s = s_new
                break
            s = s_new
        refined = abs(c @ (scipy.linalg.expm(self.M * s) @ z))
        return float(max(value, refined))


def _frequency_response(A, B, C, D, omega: np.ndarray) -> np.ndarray:
    """SISO L(j omega) for an array of frequencies (one batched solve)."""
    n = A.shape[0]
    lhs = 1j * omega[:, None, None] * np.eye(n)[None] - A[None]
    rhs = np.broadcast_to(B.astype(complex), (omega.size, n, 1))
    return (C[0] @ np.linalg.solve(lhs, rhs)[..., 0].T) + D[0, 0]


def loop_figures(loop_gain: StateSpace, points_per_decade: int = 60) -> dict:
    """Ms, lower and upper gain margins, phase margin and delay margin of L(s) (SI: rad, s).

    The loop gain is evaluated on a log grid spanning two decades beyond its
    poles; sign changes of Im L (phase crossover) and of |L| - 1 (gain
    crossover) are refined with brentq, and the peak of |S| = 1/|1 + L| by a
    bounded scalar search around the grid maximum. The lower gain margin
    matters because the plant is open-loop unstable: the loop is stable for
    loop-gain factors k in (gain_margin_lower, gain_margin_upper).
    Absent crossings give None (an infinite or undefined margin).
    """
    A, B, C, D = loop_gain.A, loop_gain.B, loop_gain.C, loop_gain.D
    poles = np.abs(np.linalg.eigvals(A))
    poles = poles[poles > 0]
    lo = math.log10(max(poles.min(), 1e-3)) - 2 if poles.size else -2.0
    hi = math.log10(poles.max()) + 2 if poles.size else 6.0
    w = np.logspace(lo, hi, max(50, int((hi - lo) * points_per_decade)))
    L = _frequency_response(A, B, C, D, w)

    def at(omega: float) -> complex:
        return complex(_frequency_response(A, B, C, D, np.array([omega]))[0])

    # Phase crossovers: L(jw) real and negative, 1 + k L = 0 at k = -1/L.
    crossing_gains = []
    im = L.imag
    for j in np.nonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0)[0]:
        wc = scipy.optimize.brentq(lambda s: at(s).imag, w[j], w[j + 1], xtol=1e-14, rtol=1e-12)
        Lc = at(wc).real
        if Lc < 0:
            crossing_gains.append(-1.0 / Lc)
    if D[0, 0] < 0:  # L(inf) on the negative real axis
        crossing_gains.append(-1.0 / D[0, 0])
    below = [k for k in crossing_gains if k < 1.0]
    above = [k for k in crossing_gains if k > 1.0]
    gm_lower = max(below) if below else (0.0 if not crossing_gains else None)
    gm_upper = min(above) if above else None

    # Gain crossovers: |L| = 1.
    pm, dm = None, None
    mag = np.abs(L) - 1.0
    for j in np.nonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0)[0]:
        wc = scipy.optimize.brentq(lambda s: abs(at(s)) - 1.0, w[j], w[j + 1], xtol=1e-14, rtol=1e-12)
        phase = math.remainder(math.pi + np.angle(at(wc)), 2 * math.pi)
        if pm is None or abs(phase) < abs(pm):
            pm = phase
        if phase > 0:
            dm = phase / wc if dm is None else min(dm, phase / wc)

    S = 1.0 / np.abs(1.0 + L)
    j = int(np.argmax(S))
    lo_w, hi_w = w[max(j - 1, 0)], w[min(j + 1, w.size - 1)]
    res = scipy.optimize.minimize_scalar(lambda lw: -1.0 / abs(1.0 + at(10**lw)), bounds=(math.log10(lo_w), math.log10(hi_w)),
                                         method="bounded", options={"xatol": 1e-12})
    Ms = max(float(S[j]), -float(res.fun), 1.0 / abs(1.0 + D[0, 0]) if D[0, 0] != -1 else math.inf)
    return {"Ms": Ms, "gain_margin_lower": gm_lower, "gain_margin_upper": gm_upper, "phase_margin": pm, "delay_margin": dm}


def dominant_mode(system: StateSpace) -> dict:
    """Natural frequency and damping of the slowest oscillatory closed-loop pole pair (None without one).

    This is the "achieved bandwidth": for the closed form it is exactly the
    specified wCL, because its characteristic polynomial is
    (s + wOL)(s^2 + 2 zeta wCL s + wCL^2).
    """
    poles = system.poles
    pair = poles[poles.imag > 1e-9 * np.abs(poles)]
    if pair.size == 0:
        return {"bandwidth": None, "damping": None}
    p = pair[np.argmin(np.abs(pair.real))]
    return {"bandwidth": float(abs(p)), "damping": float(-p.real / abs(p))}
