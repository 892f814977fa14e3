"""Responses of stable closed loops to piecewise-linear inputs as sums of exponentials: one eigendecomposition per
loop, every local peak refined by Newton's method, and the derivative of a peak in the loop's matrices.

A scenario's input from rest is a sum of steps and ramps, u(t) = sum_j J_j H(t - t_j) + S_j (t - t_j)_+, so with
A = W diag(lambda) W^-1 every output is

    y(t) = Re sum_j sum_k (C W)_k [phi_s(lambda_k, t - t_j) (W^-1 B J_j)_k + phi_r(lambda_k, t - t_j) (W^-1 B S_j)_k] + D u(t)

with phi_s = (e^{lambda t} - 1) / lambda and phi_r = (e^{lambda t} - 1 - lambda t) / lambda^2: no matrix exponential,
no time stepping, any instant at O(n) cost. The eigendecomposition is taken in power-of-two balanced coordinates
(exact both ways, :mod:`maglev_opt.linalg`), where the loops' eigenvectors are well conditioned (1-norm condition
~1e2 on the worksheet's loop with a Pade-16 delay; the raw coordinates mix metres and ampere-turns).

A peak's derivative in the loop's matrices is taken at the peak's own time (the envelope theorem: y' = 0 there, or the
time is a fixed edge), through the Frechet derivative of the matrix functions in the eigenbasis (Daleckii-Krein:
divided differences of phi over the eigenvalues), O(n^2) per peak.

Everything is batched: a leading axis of models (loops), and one array of scenarios (:class:`ScenarioSet`), so a
whole model set's peaks are refined in one vectorized Newton iteration. The loops are real, so every sum over the
spectrum is taken over the real eigenvalues and one of each conjugate pair (:class:`HalfSpectrum`). Callers: the pure check (:mod:`.check`) and
the tuner's rows (:mod:`maglev_opt.design.rows`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..linalg import balancing, balancing_batch

__all__ = ["HalfSpectrum", "ModalLoops", "Peaks", "ScenarioSet", "basis_responses", "eigenbasis_derivatives", "local_maxima",
           "peak_gradients", "refine_peaks", "sampled_maxima", "sampled_peaks", "scan_grid", "scenario_responses", "Signals", "signals_at"]

#: |x| below which phi's series is used instead of its closed form: above it, expm1(x) - x loses at most
#: 2 eps / |x| of (e^x - 1 - x) (2e-12 relative), and the series' first omitted term is below eps there.
_SERIES = 1e-2
_SERIES_TERMS = 8
#: Exponents are capped here: an unstable trial loop gives huge, finite values (its rows are violated, not NaN).
_EXP_CAP = 600.0
#: Below Re(lambda t) = -40, |e^{lambda t}| < 4.3e-18 is under half an ulp of 1: e^{lambda t} - 1 is -1 to rounding,
#: and a scan takes no exponential there (most of the delay model's fast modes, over most of a horizon).
_DECAYED = 40.0


@dataclass(frozen=True)
class ScenarioSet:
    """Piecewise-linear inputs from rest, each a sum of steps and ramps: u_s(t) = sum_j J_sj H(t - t_sj) + S_sj (t - t_sj)_+.

    ``times`` (S, K) are each scenario's breakpoints (the first is 0; padded with ``horizon`` where a scenario has
    fewer, with zero jumps and slopes), ``jumps`` and ``slopes`` (S, K, m) the jump of the input and the change of its
    slope there, ``horizons`` (S,) the end of each; ``names`` say what each is.
    """

    times: np.ndarray
    jumps: np.ndarray
    slopes: np.ndarray
    horizons: np.ndarray
    names: tuple[str, ...]

    @classmethod
    def of(cls, scenarios) -> ScenarioSet:
        """The set of :class:`~maglev_opt.analysis.responses.Scenario` objects (values at their times, linear in between)."""
        parts = [_terms(s) for s in scenarios]
        K = max(len(t) for t, _, _, _ in parts)
        m = parts[0][1].shape[1]
        times = np.array([np.concatenate([t, np.full(K - len(t), h)]) for t, _, _, h in parts])
        jumps = np.array([np.vstack([j, np.zeros((K - len(j), m))]) for _, j, _, _ in parts])
        slopes = np.array([np.vstack([s, np.zeros((K - len(s), m))]) for _, _, s, _ in parts])
        return cls(times, jumps, slopes, np.array([h for *_, h in parts]), tuple(s.name for s in scenarios))

    def __len__(self) -> int:
        return len(self.horizons)

    def value(self, scenario: np.ndarray, t: np.ndarray) -> np.ndarray:
        """u(t) of scenario[i] at t[i], (P, m)."""
        d = t[:, None] - self.times[scenario]  # (P, K)
        on = d >= 0
        return np.einsum("pk,pkm->pm", on, self.jumps[scenario]) + np.einsum("pk,pkm->pm", np.where(on, d, 0.0), self.slopes[scenario])

    def rate(self, scenario: np.ndarray, t: np.ndarray) -> np.ndarray:
        """u'(t) (right derivative) of scenario[i] at t[i], (P, m)."""
        on = (t[:, None] - self.times[scenario]) >= 0
        return np.einsum("pk,pkm->pm", on, self.slopes[scenario])

    @property
    def breakpoints(self) -> np.ndarray:
        """Every distinct breakpoint of the set, sorted (kinks of the responses)."""
        live = (np.abs(self.jumps).sum(axis=2) + np.abs(self.slopes).sum(axis=2)) > 0
        return np.unique(np.concatenate([[0.0], self.times[live]]))


def _terms(scenario):
    t = np.asarray(scenario.times, dtype=float)
    v = np.asarray(scenario.values, dtype=float)
    slope = np.diff(v, axis=0) / np.diff(t)[:, None]
    jumps = np.zeros((len(t) - 1, v.shape[1]))
    jumps[0] = v[0]
    changes = np.diff(np.vstack([np.zeros((1, v.shape[1])), slope]), axis=0)
    keep = np.ones(len(t) - 1, dtype=bool)
    # A breakpoint where nothing changes adds no term (the sum of scenarios carries the others' breakpoints, where
    # its slope changes only by rounding).
    scale = np.maximum(np.abs(slope).max(axis=0), 1e-300)
    keep[1:] = np.any(np.abs(changes[1:]) > 1e-12 * scale, axis=1)
    return t[:-1][keep], jumps[keep], changes[keep], float(t[-1])


#: Taylor coefficients (of x^0 .. x^{_SERIES_TERMS - 1}) of the entire functions behind phi, one row each:
#: sum_k x^k / (k + 1)! = (e^x - 1)/x, sum_k x^k / (k + 2)! = (e^x - 1 - x)/x^2, and their derivatives in x.
_SERIES_COEFFICIENTS = np.array([[1.0 / math.factorial(k + offset) for k in range(_SERIES_TERMS)] for offset in (1, 2)]
                                + [[(k + 1) / math.factorial(k + 1 + offset) for k in range(_SERIES_TERMS)] for offset in (1, 2)])


def _series(x: np.ndarray, count: int = 2) -> np.ndarray:
    """The first ``count`` rows of :data:`_SERIES_COEFFICIENTS` as functions of x, (count, *x.shape), by Horner's rule:
    (e^x - 1)/x, (e^x - 1 - x)/x^2 and (with count 4) their derivatives, accurate where x is small."""
    coefficients = _SERIES_COEFFICIENTS[:count].reshape((count,) + (1,) * x.ndim + (_SERIES_TERMS,))
    out = np.broadcast_to(coefficients[..., -1], (count,) + x.shape).astype(x.dtype)
    for k in range(_SERIES_TERMS - 2, -1, -1):
        out = out * x + coefficients[..., k]
    return out


def _capped(x: np.ndarray) -> np.ndarray:
    return np.where(x.real > _EXP_CAP, _EXP_CAP + 1j * x.imag, x)


def _phi(lam: np.ndarray, tau: np.ndarray, with_lambda: bool = False):
    """phi_s, phi_r, e^{lam tau} (phi_s' = e, phi_r' = phi_s, phi_s'' = lam e, phi_r'' = e) at (lam, tau) broadcast,
    accurate near lam tau = 0; zero where tau < 0 (the term has not started). With ``with_lambda`` also
    d phi_s / d lam and d phi_r / d lam (the divided differences' diagonal)."""
    started = tau >= 0
    tp = np.where(started, tau, 0.0)  # a term not started has x = 0, so phi_s, phi_r and their derivatives are 0
    x = lam * tp
    if np.any(x.real > _EXP_CAP):
        x = _capped(x)
    decayed = x.real < -_DECAYED
    if decayed.any():  # e^x - 1 = -1 to rounding there (:data:`_DECAYED`)
        em1 = np.full(x.shape, -1.0 + 0j)
        live = ~decayed
        em1[live] = np.expm1(x[live])
    else:
        em1 = np.expm1(x)
    small = np.abs(x) < _SERIES
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = 1.0 / np.where(small, 1.0, x)
        e1 = em1 * inv
        ramp = em1 - x
        e2 = ramp * inv * inv
        if with_lambda:
            d1 = (x * em1 - ramp) * inv * inv  # (x e^x - (e^x - 1)) / x^2
            d2 = (em1 * x - 2.0 * ramp) * inv * inv * inv
    if small.any():
        series = _series(x[small], 4 if with_lambda else 2)
        e1[small], e2[small] = series[0], series[1]
        if with_lambda:
            d1[small], d2[small] = series[2], series[3]
    out = (tp * e1, tp * tp * e2, np.where(started, em1 + 1.0, 0.0))
    if with_lambda:
        t2 = tp * tp
        out += (t2 * d1, t2 * tp * d2)
    return out


@dataclass(frozen=True)
class HalfSpectrum:
    """Every real eigenvalue and one of each conjugate pair (the one with Im > 0) of each loop of a batch, padded to one
    width h: a real loop's sum Re sum_k a_k f(lambda_k) over its spectrum, for any f with f(conj z) = conj f(z) (phi,
    e^{lambda t}, their divided differences), is Re sum_j (a_j + conj a_j') f(lambda_j) over these (j' the pair's other
    member, :meth:`fold`): the same sum with half the complex exponentials.

    LAPACK returns a conjugate pair as adjacent exact conjugates, Im > 0 first, and their eigenvectors as exact
    conjugates too; an eigenvalue not so paired stands alone. Padding repeats a kept eigenvalue with zero weight.
    """

    index: np.ndarray  # (M, h) into the spectrum
    paired: np.ndarray  # (M, h) bool: the entry stands for a pair (its other member at index + 1)
    kept: np.ndarray  # (M, h) bool: not padding
    source: np.ndarray  # (M, n) each eigenvalue's entry in the half
    mirrored: np.ndarray  # (M, n) bool: the eigenvalue is its entry's conjugate (a pair's second member)
    lam: np.ndarray  # (M, h)

    @classmethod
    def of(cls, lam: np.ndarray) -> HalfSpectrum:
        M, n = lam.shape
        upper = np.zeros((M, n), dtype=bool)
        upper[:, :-1] = (lam[:, :-1].imag > 0) & (lam[:, 1:] == np.conj(lam[:, :-1]))
        mirrored = np.zeros((M, n), dtype=bool)
        mirrored[:, 1:] = upper[:, :-1]
        keep = ~mirrored
        h = int(keep.sum(axis=1).max()) if M else n
        order = np.argsort(mirrored, axis=1, kind="stable")[:, :h]  # the kept ones first, in spectrum order
        kept = np.take_along_axis(keep, order, axis=1)
        index = np.where(kept, order, order[:, :1])
        paired = np.take_along_axis(upper, index, axis=1) & kept
        source = np.cumsum(keep, axis=1) - 1  # a pair's second member shares its first's entry
        return cls(index, paired, kept, source, mirrored, np.take_along_axis(lam, index, axis=1))

    @property
    def conjugate(self) -> np.ndarray:
        """(M, n): the index of each eigenvalue's conjugate in the spectrum (itself if real or unpaired)."""
        n = self.source.shape[1]
        k = np.arange(n)[None, :]
        first = np.zeros_like(self.mirrored)
        first[:, :-1] = self.mirrored[:, 1:]
        return np.where(first, k + 1, np.where(self.mirrored, k - 1, k))

    def fold(self, a: np.ndarray, model=None) -> np.ndarray:
        """The weights a (R, ..., n) over the spectrum as weights (R, ..., h) over the half: a_j + conj a_j' for a pair,
        a_j alone otherwise, 0 for padding. Rows are the loops (``model`` None) or entries of loops ``model`` (R,)."""
        sel = slice(None) if model is None else model
        index, paired, kept = self.index[sel], self.paired[sel], self.kept[sel]
        shape = (len(index),) + (1,) * (a.ndim - 2) + (index.shape[1],)
        first = np.take_along_axis(a, index.reshape(shape), axis=-1)
        second = np.take_along_axis(a, np.minimum(index + 1, a.shape[-1] - 1).reshape(shape), axis=-1)
        return np.where(kept.reshape(shape), first + np.where(paired.reshape(shape), np.conj(second), 0.0), 0.0)

    def expand(self, v: np.ndarray, model=None) -> np.ndarray:
        """Values v (R, ..., h) of a function with f(conj z) = conj f(z) on the half, on the whole spectrum (R, ..., n)."""
        sel = slice(None) if model is None else model
        source, mirrored = self.source[sel], self.mirrored[sel]
        shape = (len(source),) + (1,) * (v.ndim - 2) + (source.shape[1],)
        out = np.take_along_axis(v, source.reshape(shape), axis=-1)
        return np.where(mirrored.reshape(shape), np.conj(out), out)


@dataclass(frozen=True)
class ModalLoops:
    """The eigendecomposition of a batch of loops (A, B, C, D), in their own coordinates: A = W diag(lam) W^-1.

    ``chat`` = C W and ``bhat`` = W^-1 B; ``cond`` is each W's 1-norm condition number in balanced coordinates
    (rounding in the sums grows with it); a loop above :attr:`COND_LIMIT` is :attr:`defective` (not to be summed).
    """

    lam: np.ndarray  # (M, n) complex
    W: np.ndarray  # (M, n, n)
    Winv: np.ndarray  # (M, n, n)
    chat: np.ndarray  # (M, p, n)
    bhat: np.ndarray  # (M, n, m)
    D: np.ndarray  # (M, p, m)
    cond: np.ndarray  # (M,)
    scale: np.ndarray | None = None  # (M, n): the power-of-two balancing used (reusable at nearby designs)

    COND_LIMIT = 1e8

    @classmethod
    def of(cls, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, scale: np.ndarray | None = None) -> ModalLoops:
        """Batched: A (M, n, n), B (M, n, m), C (M, p, n), D (M, p, m); ``scale`` a balancing to use instead of a new one
        (any power-of-two diagonal is an exact similarity: a nearby design's balancing serves)."""
        A = np.asarray(A, dtype=float)
        M, n, _ = A.shape
        ok = np.all(np.isfinite(A), axis=(1, 2))
        if scale is None or scale.shape != (M, n):
            # LAPACK's balancing per loop (its sequential sweeps balance ~3x better than a batched one: the 1-norm
            # condition of the worksheet loop's eigenvectors 280 against 840); a screen of many designs batches it.
            scale = np.ones((M, n))
            if M > 64:
                scale = balancing_batch(np.where(ok[:, None, None], A, 0.0))
            else:
                for i in np.flatnonzero(ok):
                    scale[i] = balancing(A[i])
        Ab = np.where(ok[:, None, None], A / scale[:, :, None] * scale[:, None, :], 0.0)
        lam, V = np.linalg.eig(Ab)
        with np.errstate(all="ignore"):
            try:
                Vinv = np.linalg.inv(V)
            except np.linalg.LinAlgError:  # a singular eigenvector matrix: defective; its sums are not to be used
                Vinv = np.stack([np.linalg.pinv(v) for v in V])
            cond = np.abs(V).sum(axis=1).max(axis=1) * np.abs(Vinv).sum(axis=1).max(axis=1)
        cond = np.where(ok & np.isfinite(cond), cond, np.inf)
        W = V * scale[:, :, None]
        Winv = Vinv / scale[:, None, :]
        return cls(lam, W, Winv, np.asarray(C, dtype=float) @ W, Winv @ np.asarray(B, dtype=float), np.asarray(D, dtype=float), cond, scale)

    def subset(self, index) -> ModalLoops:
        """The loops ``index`` of the batch."""
        return ModalLoops(*(getattr(self, f)[index] for f in ("lam", "W", "Winv", "chat", "bhat", "D", "cond")),
                          None if self.scale is None else self.scale[index])

    @property
    def spectral_abscissa(self) -> np.ndarray:
        return self.lam.real.max(axis=1)

    @cached_property
    def half(self) -> HalfSpectrum:
        """The real eigenvalues and one of each conjugate pair (:class:`HalfSpectrum`): the sums' complex work halved."""
        return HalfSpectrum.of(self.lam)

    @property
    def defective(self) -> np.ndarray:
        return ~(self.cond < self.COND_LIMIT)


@dataclass(frozen=True)
class Peaks:
    """Local maxima of |y|: one entry per peak, each naming its model, output and scenario (indices into the loops,
    C's rows and the :class:`ScenarioSet`), with its time tau on the row's own clock (before any shift), its value y
    (signed) and whether it sits at an edge (0+, a breakpoint, the end), where y' need not vanish."""

    model: np.ndarray  # (P,) int
    output: np.ndarray  # (P,) int
    scenario: np.ndarray  # (P,) int
    tau: np.ndarray  # (P,)
    value: np.ndarray  # (P,) signed
    edge: np.ndarray  # (P,) bool

    FIELDS = ("model", "output", "scenario", "tau", "value", "edge")

    @property
    def size(self) -> np.ndarray:
        return np.abs(self.value)

    def take(self, index) -> Peaks:
        return Peaks(*(np.asarray(getattr(self, f))[index] for f in self.FIELDS))

    @classmethod
    def concatenate(cls, parts) -> Peaks:
        parts = [p for p in parts if len(p)]
        if not parts:
            return cls.empty()
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in cls.FIELDS))

    @classmethod
    def empty(cls) -> Peaks:
        return cls(*(np.zeros(0, dtype=d) for d in (int, int, int, float, float, bool)))

    def __len__(self) -> int:
        return len(self.tau)


def _coefficients(loops: ModalLoops, scenarios: ScenarioSet, model: np.ndarray, scenario: np.ndarray):
    """(beta_J, beta_S): (P, K, n) modal amplitudes of each entry's scenario's steps and ramps at its loop (computed
    per loop and scenario, fewer than the entries)."""
    both = np.concatenate([scenarios.jumps, scenarios.slopes], axis=1)  # (S, 2K, m)
    amplitudes = np.einsum("mnu,sku->mskn", loops.bhat, both)[model, scenario]  # (P, 2K, n)
    K = scenarios.jumps.shape[1]
    return amplitudes[:, :K], amplitudes[:, K:]


class Signals:
    """One (model, output, scenario) signal per entry, its modal weights computed once (folded onto the
    :class:`HalfSpectrum`): y, y', y'' at any times."""

    def __init__(self, loops: ModalLoops, scenarios: ScenarioSet, model, output, scenario):
        bJ, bS = _coefficients(loops, scenarios, model, scenario)  # (P, K, n)
        chat = loops.chat[model, output, :][:, None, :]  # (P, 1, n)
        half = loops.half
        self.lam = half.lam[model][:, None, :]  # (P, 1, h)
        self.wJ, self.wS = half.fold(chat * bJ, model), half.fold(chat * bS, model)  # (P, K, h)
        self.w2 = self.wJ * self.lam + self.wS  # y'' = Re sum (wJ lam + wS) e^{lam t}
        self.times = scenarios.times[scenario]  # (P, K)
        self.D = loops.D[model, output, :]  # (P, m)
        self.jumps, self.slopes = scenarios.jumps[scenario], scenarios.slopes[scenario]  # (P, K, m)

    def at(self, tau: np.ndarray, index=None):
        """(y, y', y'') of the entries ``index`` (all by default) at times ``tau`` (one per entry)."""
        sl = slice(None) if index is None else index
        lam, wJ, wS, times = self.lam[sl], self.wJ[sl], self.wS[sl], self.times[sl]
        d = tau[:, None] - times  # (P, K)
        phi_s, phi_r, ex = _phi(lam, d[:, :, None])
        y = (np.einsum("pkh,pkh->p", wJ, phi_s) + np.einsum("pkh,pkh->p", wS, phi_r)).real
        y1 = (np.einsum("pkh,pkh->p", wJ, ex) + np.einsum("pkh,pkh->p", wS, phi_s)).real
        y2 = np.einsum("pkh,pkh->p", self.w2[sl], ex).real
        on = d >= 0
        D = self.D[sl]
        u = np.einsum("pk,pkm->pm", on, self.jumps[sl]) + np.einsum("pk,pkm->pm", np.where(on, d, 0.0), self.slopes[sl])
        du = np.einsum("pk,pkm->pm", on, self.slopes[sl])
        return y + (D * u).sum(axis=1), y1 + (D * du).sum(axis=1), y2


def signals_at(loops: ModalLoops, scenarios: ScenarioSet, model, output, scenario, tau):
    """y, y', y'' of one (model, output, scenario) triple per entry, each at its own time tau: arrays (P,)."""
    return Signals(loops, scenarios, model, output, scenario).at(np.asarray(tau, dtype=float))


def scan_grid(loops: ModalLoops, scenarios: ScenarioSet, outputs, end: float, resolution: float = 0.4, floor: float = 1e-10) -> np.ndarray:
    """Times on [0, end] fine enough that no local extremum of an output hides between two of them, for every loop and
    every scenario of the set at once.

    After each breakpoint the step is ``resolution`` / |lambda| of the fastest mode that still counts there: a mode
    stops counting once its largest amplitude in any output, times e^{Re(lambda) t}, falls below ``floor`` of that
    output's scale. Every mode that counts turns or decays by at most ``resolution`` rad between neighbours, so a
    sample next to a local maximum of |y| is close to it, and Newton's method starts in its basin. Breakpoints are
    samples (y' jumps there).
    """
    lam = loops.lam  # (M, n)
    mag = np.maximum(np.abs(lam), 1e-300)
    chat = np.abs(loops.chat[:, list(outputs), :])  # (M, q, n)
    # |W^-1 B| times the largest step and ramp of the set: each mode's amplitude at the start of its term.
    bhat = np.abs(loops.bhat)  # (M, n, m)
    J = np.abs(scenarios.jumps).max(axis=(0, 1))  # (m,)
    S = np.abs(scenarios.slopes).max(axis=(0, 1))
    amp = chat * ((bhat @ J) / mag + (bhat @ S) / mag ** 2)[:, None, :]  # (M, q, n)
    rel = amp / np.maximum(amp.sum(axis=2, keepdims=True), 1e-300)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        life = np.log(np.maximum(rel, 1e-300) / floor) / np.maximum(-lam.real[:, None, :], 1e-300)  # (M, q, n)
    life = np.where(rel > floor, life, -1.0).max(axis=(0, 1))  # (n,): one grid for every model and output
    rates = mag.max(axis=0)  # (n,)
    breakpoints = scenarios.breakpoints
    pieces = [np.array([0.0, end]), breakpoints[breakpoints <= end], scenarios.horizons[scenarios.horizons <= end]]
    for t0 in breakpoints[breakpoints < end]:
        top = end - t0
        edges = np.unique(np.concatenate([[0.0, top], np.clip(life[life > 0], 0.0, top)]))
        for a, b in zip(edges[:-1], edges[1:]):
            alive = rates[life > a]  # every mode that counts somewhere in (a, b]
            rate = max(float(alive.max()) if alive.size else 0.0, 64.0 / top)  # at least 64 points over the interval
            pieces.append(t0 + np.arange(a, b, resolution / rate))
    grid = np.unique(np.concatenate(pieces))
    return grid[(grid >= 0) & (grid <= end)]


def basis_responses(loops: ModalLoops, breakpoints, outputs, tau: np.ndarray) -> np.ndarray:
    """Every output's response to a unit step and a unit ramp in each input at each breakpoint, on the times ``tau``:
    (M, q, m, K, 2, T) for q = len(outputs), m inputs, K = len(breakpoints); [..., 0, :] the step, [..., 1, :] the ramp.

    A scenario's output is the combination of these with its jumps and slope changes (:func:`scenario_responses`):
    one exponential per mode, breakpoint and time serves every scenario and sign pattern (e^{lambda t} - 1 by expm1;
    the ramp's e^{lambda t} - 1 - lambda t loses digits only below the rounding of the whole sum), taken once per
    conjugate pair (:class:`HalfSpectrum`) and not where the mode has decayed below rounding. No feedthrough.
    """
    tau = np.asarray(tau, dtype=float)
    half = loops.half
    lam = half.lam[:, :, None, None]  # (M, h, 1, 1)
    d = tau[None, :] - np.asarray(breakpoints, dtype=float)[:, None]  # (K, T)
    started = d >= 0
    x = lam * np.where(started, d, 0.0)  # (M, h, K, T)
    if np.any(x.real > _EXP_CAP):
        x = _capped(x)
    # Before its breakpoint a term is zero (em1 = x = 0); once decayed, e^x - 1 = -1 to rounding (:data:`_DECAYED`).
    live = started & (x.real > -_DECAYED)
    em1 = np.empty(x.shape, dtype=complex)
    em1[...] = np.where(started, -1.0, 0.0)
    em1[live] = np.expm1(x[live])
    M, h, K, T = em1.shape
    phi = np.empty((M, h, K, 2, T), dtype=complex)
    inverse = 1.0 / lam
    np.multiply(em1, inverse, out=phi[:, :, :, 0])
    em1 -= x
    np.multiply(em1, inverse * inverse, out=phi[:, :, :, 1])
    residues = loops.chat[:, list(outputs), None, :] * np.swapaxes(loops.bhat, 1, 2)[:, None, :, :]  # (M, q, m, n)
    q, m = residues.shape[1], residues.shape[2]
    folded = half.fold(residues).reshape(M, q * m, h)
    out = (folded @ phi.reshape(M, h, K * 2 * T)).real
    return out.reshape(M, q, m, K, 2, T)


def scenario_responses(basis: np.ndarray, loops: ModalLoops, scenarios: ScenarioSet, breakpoints, outputs, tau) -> np.ndarray:
    """Every scenario's outputs (S, M, q, T) from :func:`basis_responses` (its breakpoints among ``breakpoints``),
    feedthrough included."""
    index = np.searchsorted(breakpoints, scenarios.times)  # (S, K); padded entries carry zero weights
    index = np.minimum(index, len(breakpoints) - 1)
    S, K, m = scenarios.jumps.shape
    weights = np.zeros((S, m, len(breakpoints), 2))
    for s in range(S):
        for k in range(K):
            weights[s, :, index[s, k], 0] += scenarios.jumps[s, k]
            weights[s, :, index[s, k], 1] += scenarios.slopes[s, k]
    D = loops.D[:, list(outputs), :]  # (M, q, m)
    u = np.stack([scenarios.value(np.full(len(tau), s), np.asarray(tau, dtype=float)) for s in range(S)])  # (S, T, m)
    M, q, T = basis.shape[0], basis.shape[1], basis.shape[-1]
    # One (S, c) @ (c, M q T) product, c = (input, breakpoint, step/ramp), and one (M q, m) @ (m, T) per scenario for
    # the feedthrough: the result laid out (S, M, q, T), as the peak searches read it.
    out = np.tensordot(weights.reshape(S, -1), basis.reshape(M, q, -1, T), axes=([1], [2]))  # (S, M, q, T)
    out += np.matmul(D.reshape(M * q, m), u.transpose(0, 2, 1)).reshape(S, M, q, T)
    return out


#: Response samples formed at once by :func:`sampled_peaks` (4 MB): a first scan of hundreds of loops on thousands of
#: samples would otherwise touch 100 MB of fresh memory, slower than the sums themselves (0.2 s of page faults).
_BLOCK_SAMPLES = 2 ** 19


def sampled_peaks(loops: ModalLoops, scenarios: ScenarioSet, outputs, tau: np.ndarray, ends: np.ndarray, *,
                  relative: float = 0.0, keep: int | None = None) -> tuple[Peaks, np.ndarray, np.ndarray]:
    """Every local maximum of |y| on the samples ``tau`` (:func:`scan_grid`) of every output in ``outputs`` of every
    scenario at every loop, on [0, ends[s, o]] (``ends`` (S, q); ``relative`` and ``keep`` as :func:`local_maxima`):
    the :class:`Peaks` at their samples (``output`` indexes ``outputs``) and each one's bracket (lo, hi) between its
    neighbouring samples, where :func:`refine_peaks` looks for it. The responses are formed a block of loops at a time
    (:data:`_BLOCK_SAMPLES`); the peaks come as one :func:`local_maxima` of all of them would give them."""
    tau = np.asarray(tau, dtype=float)
    M, S, q, T = loops.lam.shape[0], len(scenarios), len(outputs), len(tau)
    breakpoints = scenarios.breakpoints
    per_block = max(1, _BLOCK_SAMPLES // (S * q * T))
    parts = []
    for start in range(0, M, per_block):
        block = loops if per_block >= M else loops.subset(slice(start, start + per_block))
        Y = scenario_responses(basis_responses(block, breakpoints, outputs, tau), block, scenarios, breakpoints, outputs, tau)
        si, mi, oi, ki = local_maxima(Y, tau, np.broadcast_to(ends[:, None, :], Y.shape[:3]), relative=relative, keep=keep)
        parts.append((si, mi + start, oi, ki, Y[si, mi, oi, ki]))
    si, mi, oi, ki, value = (np.concatenate(f) for f in zip(*parts))
    if len(parts) > 1:  # row by row over all loops, each row's own order kept
        order = np.argsort((si * M + mi) * q + oi, kind="stable")
        si, mi, oi, ki, value = si[order], mi[order], oi[order], ki[order], value[order]
    end = ends[si, oi]
    lo = tau[np.maximum(ki - 1, 0)]
    hi = np.minimum(tau[np.minimum(ki + 1, T - 1)], end)
    edge = np.isin(tau[ki], breakpoints) | (ki == 0) | (tau[ki] >= end * (1 - 1e-15))
    return Peaks(mi, oi, si, tau[ki], value, edge), lo, hi


def sampled_maxima(loops: ModalLoops, scenarios: ScenarioSet, outputs, tau: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """The largest |y| on the samples ``tau`` in [0, ends[s, o]] of every output of every scenario at every loop,
    (S, M, q), formed a block of loops at a time like :func:`sampled_peaks`."""
    tau = np.asarray(tau, dtype=float)
    M, S, q, T = loops.lam.shape[0], len(scenarios), len(outputs), len(tau)
    breakpoints = scenarios.breakpoints
    inside = tau[None, None, None, :] <= ends[:, None, :, None]
    per_block = max(1, _BLOCK_SAMPLES // (S * q * T))
    out = np.empty((S, M, q))
    for start in range(0, M, per_block):
        block = loops if per_block >= M else loops.subset(slice(start, start + per_block))
        Y = scenario_responses(basis_responses(block, breakpoints, outputs, tau), block, scenarios, breakpoints, outputs, tau)
        out[:, start:start + per_block] = np.where(inside, np.abs(Y), 0.0).max(axis=3)
    return out


def local_maxima(y: np.ndarray, tau: np.ndarray, ends: np.ndarray, relative: float = 0.0, keep: int | None = None):
    """Indices (..., sample) of the samples of |y| (..., T) that are local maxima on each row's interval [0, ends]
    (``ends`` broadcast against y's leading axes); with ``relative`` > 0 only those at least that fraction of their
    row's largest sample, and with ``keep`` only that many of the largest per row. They come row by row (C order of
    the leading axes), by sample, or with ``keep`` largest first."""
    shape = y.shape
    T = shape[-1]
    a = np.abs(y).reshape(-1, T)  # (rows, T), a copy
    outside = tau[None, :] > (np.broadcast_to(ends, shape[:-1]).reshape(-1) * (1 + 1e-15))[:, None]
    a[outside] = -np.inf
    local = np.empty(a.shape, dtype=bool)
    if T > 1:
        np.greater_equal(a[:, 1:-1], a[:, :-2], out=local[:, 1:-1])
        local[:, 1:-1] &= a[:, 1:-1] >= a[:, 2:]
        local[:, 0], local[:, -1] = a[:, 0] >= a[:, 1], a[:, -1] >= a[:, -2]
    else:  # a single sample is its own maximum (unless NaN), as between two samples at -inf
        local[:] = ~np.isnan(a)
    local &= ~outside
    if relative > 0:
        local &= a >= relative * a.max(axis=-1, keepdims=True)
    rows, k = np.nonzero(local)  # row by row, by sample
    if len(k) > 1:
        kept = _without_ripples(a, rows, k)
        rows, k = rows[kept], k[kept]
    if keep is not None and len(k):
        # The largest few samples of each row: ripples on a plateau beyond them differ by less than the peaks'
        # accuracy. Each round takes every row's largest left (the earliest of a tie).
        value = a[rows, k]
        starts = np.flatnonzero(np.concatenate([[True], rows[1:] != rows[:-1]]))
        segment = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, len(rows))))
        picked, rank = [], []
        for r in range(keep):
            top = np.maximum.reduceat(value, starts)
            hit = np.flatnonzero((value == top[segment]) & (value > -np.inf))
            if not len(hit):
                break
            hit = hit[np.unique(segment[hit], return_index=True)[1]]  # one per row
            picked.append(hit), rank.append(np.full(len(hit), r))
            value[hit] = -np.inf
        picked, rank = np.concatenate(picked), np.concatenate(rank)
        chosen = picked[np.lexsort((rank, rows[picked]))]
        rows, k = rows[chosen], k[chosen]
    return (np.unravel_index(rows, shape[:-1]) if len(shape) > 1 else ()) + (k,)


def _without_ripples(a: np.ndarray, rows: np.ndarray, k: np.ndarray, depth: float = 1e-6) -> np.ndarray:
    """Which of the local maxima (rows, k) of a (R, T), row by row and by sample, are not ripples on a plateau: a
    maximum whose neighbouring maximum in the same row is at least as large, with |y| between the two never dipping
    below (1 - depth) of the smaller, is the same peak."""
    T = a.shape[-1]
    line = a.reshape(-1)
    if not np.isfinite(line.max()):  # NaN or inf somewhere: neither may pose as a dip or a peak
        line = np.where(np.isfinite(line), line, -np.inf)
    flat = rows * T + k  # increasing
    value = line[flat]
    same = rows[1:] == rows[:-1]  # pair (i, i+1) in one row
    # min of |y| over [k_i, k_{i+1}] for every consecutive pair at once (reduceat's segments end where the next begins).
    dips = np.minimum(np.minimum.reduceat(line, flat)[:-1], line[flat[1:]])
    dips = np.where(same, dips, -np.inf)
    smaller = np.minimum(value[:-1], value[1:])
    flat_pair = same & (dips >= (1 - depth) * smaller)
    drop = np.zeros(len(k), dtype=bool)
    drop[:-1] |= flat_pair & (value[:-1] <= value[1:])  # the left one is the smaller of a flat pair
    drop[1:] |= flat_pair & (value[1:] < value[:-1])
    return ~drop


def refine_peaks(loops: ModalLoops, scenarios: ScenarioSet, peaks: Peaks, lo: np.ndarray, hi: np.ndarray,
                 iterations: int = 12) -> Peaks:
    """Newton on y'(tau) = 0 from each peak's time, safeguarded by bisection inside [lo, hi]; an edge peak (or one
    whose search runs into an end of its bracket, where y' does not vanish) is the larger end, unless |y| rises
    from it into its piece: then the maximum between it and its neighbour.

    The refined |value| is never below the starting one: if Newton lands lower, the best point seen is kept.
    """
    if len(peaks) == 0:
        return peaks
    m, o, s = peaks.model, peaks.output, peaks.scenario
    t = np.clip(peaks.tau.astype(float), lo, hi)
    signals = Signals(loops, scenarios, m, o, s)
    y0, d1, d2 = signals.at(t)
    sign = np.where(y0 < 0, -1.0, 1.0)
    a, b = lo.astype(float).copy(), hi.astype(float).copy()
    best_t, best_v = t.copy(), y0.copy()
    # An edge sample whose |y| still rises into its piece hides a maximum between it and its neighbour (a jump
    # through the feedthrough, then a slow rise: no grid spacing rules that out): search that side only. The side
    # behind a breakpoint is another piece of the response, so a breakpoint edge looks right, a horizon end left.
    rising = sign * d1
    # Where y' vanishes at the edge too (a guideway step on a normal-conducting magnet: the flux holds, so the gap's
    # first two derivatives are zero there and it rises as t^3), a probe a little inside the piece says whether it rises.
    flat = peaks.edge & ~(rising > 0) & (hi > t)
    if flat.any():
        idx = np.flatnonzero(flat)
        probe = signals.at(t[idx] + 1e-3 * (hi[idx] - t[idx]), idx)[0]
        rising[idx[sign[idx] * probe > sign[idx] * y0[idx]]] = 1.0
    right = peaks.edge & (rising > 0) & (hi > t)
    left = peaks.edge & (rising < 0) & (hi <= t) & (lo < t)
    a = np.where(right, t, a)
    b = np.where(left, t, b)
    active = ~peaks.edge | right | left
    for _ in range(iterations):
        if not active.any():
            break
        g = sign * d1  # derivative of |y| (locally sign * y)
        a = np.where(active & (g > 0), t, a)  # keep the bracket around the root of g
        b = np.where(active & (g < 0), t, b)
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = t - d1 / d2
        ok = np.isfinite(newton) & (newton > a) & (newton < b) & (sign * d2 < 0)
        nxt = np.where(ok, newton, 0.5 * (a + b))
        done = (np.abs(nxt - t) <= 1e-14 * np.maximum(np.abs(t), 1e-300)) | (b - a <= 1e-14 * np.maximum(1.0, np.abs(t)))
        # A converged entry stays where it was evaluated (the step it would take is below 1e-14 of its time).
        active &= ~done
        idx = np.flatnonzero(active)
        if not len(idx):
            break
        t[idx] = nxt[idx]
        y0i, d1i, d2i = signals.at(t[idx], idx)
        y0[idx], d1[idx], d2[idx] = y0i, d1i, d2i
        better = sign[idx] * y0i > sign[idx] * best_v[idx]
        best_t[idx[better]], best_v[idx[better]] = t[idx[better]], y0i[better]
    # Where the search ran into an end of its bracket (or the peak is an edge), the larger end.
    tol = 1e-12 * np.maximum(1.0, np.abs(best_t))
    ends = peaks.edge | (np.abs(best_t - lo) <= tol) | (np.abs(best_t - hi) <= tol)
    if ends.any():
        idx = np.flatnonzero(ends)
        for end in (lo, hi):
            ye = signals.at(end[idx], idx)[0]
            better = sign[idx] * ye > sign[idx] * best_v[idx]
            best_t[idx[better]], best_v[idx[better]] = end[idx][better], ye[better]
    edge = peaks.edge | (np.abs(best_t - lo) <= tol) | (np.abs(best_t - hi) <= tol)
    return Peaks(m, o, s, best_t, best_v, edge)


def eigenbasis_derivatives(loops: ModalLoops, dA: np.ndarray) -> np.ndarray:
    """W^-1 dA W per model and parameter, (M, r, n, n): the derivative of A in its eigenbasis. Its diagonal is the
    eigenvalues' derivatives (simple eigenvalues)."""
    return loops.Winv[:, None] @ dA @ loops.W[:, None]


def peak_gradients(loops: ModalLoops, scenarios: ScenarioSet, peaks: Peaks, Ahat: np.ndarray, dB: np.ndarray, dC: np.ndarray,
                   dD: np.ndarray) -> np.ndarray:
    """d y(tau*) / d theta of each peak at its own time tau* (envelope theorem), (P, r), for parameters theta whose
    derivatives of the loops' matrices are ``Ahat`` = :func:`eigenbasis_derivatives` (M, r, n, n), dB (M, r, n, m),
    dC (M, r, p, n) and dD (M, r, p, m).

    y = sum_j c^T F_j(A) B u_j + d^T u with F_j = phi_j(A, tau - t_j); the derivative of F_j in A along E is
    W [(W^-1 E W) o Phi1_j] W^-1 (Daleckii-Krein), Phi1_j the divided differences of phi_j over the eigenvalues.
    The weight Xi[i, k] of (W^-1 dA W)[i, k] in Re y' is the conjugate of Xi[i', k'] (i', k' the conjugates; the
    eigenvectors are exact conjugates, W^-1 B to rounding), so Xi is taken on the rows of the :class:`HalfSpectrum`
    only, the conjugate rows' share carried by their pair's row of the folded W^-1 dA W.
    """
    r = Ahat.shape[1]
    if len(peaks) == 0:
        return np.zeros((0, r))
    m, o, s, t = peaks.model, peaks.output, peaks.scenario, peaks.tau
    half = loops.half
    chat = loops.chat[m, o, :]  # (P, n)
    d = t[:, None] - scenarios.times[s]  # (P, K)
    phi_s, phi_r, _, dls, dlr = _phi(half.lam[m][:, None, :], d[:, :, None], with_lambda=True)  # (P, K, h)
    bJ, bS = _coefficients(loops, scenarios, m, s)  # (P, K, n)
    # 1 / (lam_i - lam_k), rows i over the half, once per model (the divided differences' denominators), not per peak.
    models, back = np.unique(m, return_inverse=True)
    lam_i, lam_k = half.lam[models][:, :, None], loops.lam[models][:, None, :]
    dl = lam_i - lam_k  # (U, h, n)
    near = np.abs(dl) <= 1e-7 * np.maximum(np.abs(lam_i), np.abs(lam_k)) + 1e-300
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(near, 0.0, 1.0 / np.where(near, 1.0, dl))
    # sum_j Phi1_j[i, k] b_jk = (G[i, k] - g[k]) / (lam_i - lam_k), G[i, k] = sum_j phi_j(lam_i) b_jk and g the modal
    # state the terms build, g[k] = sum_j phi_j(lam_k) b_jk; on and near the diagonal (few entries) the mean of the
    # derivatives, sum_j (dphi_j(lam_i) + dphi_j(lam_k)) b_jk / 2.
    full_s, full_r = half.expand(phi_s, m), half.expand(phi_r, m)  # (P, K, n)
    G = np.swapaxes(phi_s, 1, 2) @ bJ + np.swapaxes(phi_r, 1, 2) @ bS  # (P, h, n)
    g = (full_s * bJ).sum(axis=1) + (full_r * bS).sum(axis=1)  # (P, n)
    inner = (G - g[:, None, :]) * inv[back]
    pn, i, k = np.nonzero(near[back])
    dk_s, dk_r = half.expand(dls, m), half.expand(dlr, m)  # (P, K, n): the derivatives at lam_k
    mean = (dls[pn, :, i] + dk_s[pn, :, k]) * bJ[pn, :, k] + (dlr[pn, :, i] + dk_r[pn, :, k]) * bS[pn, :, k]
    inner[pn, i, k] = 0.5 * mean.sum(axis=1)
    Xi = np.take_along_axis(chat, half.index[m], axis=1)[:, :, None] * inner
    # W^-1 dA W with rows over the half: row i plus the conjugate of row i' (columns conjugated too) for a pair.
    index = half.index[models][:, None, :, None]
    Au = Ahat[models]
    mirror = np.take_along_axis(np.take_along_axis(Au, np.minimum(index + 1, Au.shape[2] - 1), axis=2),
                                half.conjugate[models][:, None, None, :], axis=3)
    paired, kept = half.paired[models][:, None, :, None], half.kept[models][:, None, :, None]
    Af = np.where(kept, np.take_along_axis(Au, index, axis=2) + np.where(paired, np.conj(mirror), 0.0), 0.0)
    P = len(t)
    # sum_ik Xi[i, k] Af[i, k] per peak, one product per model (not its Af copied to every peak: 15 MB at 72 models)
    Xi, Af = Xi.reshape(P, -1), Af.reshape(len(models), r, -1)
    grad = np.empty((P, r), dtype=complex)
    order = np.argsort(back, kind="stable")
    starts = np.searchsorted(back[order], np.arange(len(models) + 1))
    for u in range(len(models)):
        mine = order[starts[u]:starts[u + 1]]
        grad[mine] = Xi[mine] @ Af[u].T
    # The output row: (dC W) g; the input: sum_j chat o phi_j (W^-1 dB (J_j, S_j)).
    dCW = dC[models] @ loops.W[models][:, None]  # (U, r, p, n), once per model
    grad += np.einsum("prn,pn->pr", dCW[back, :, o, :], g)
    WdB = loops.Winv[models][:, None] @ dB[models]  # (U, r, n, mu), once per model
    v = np.einsum("pjn,pju->pnu", full_s, scenarios.jumps[s]) + np.einsum("pjn,pju->pnu", full_r, scenarios.slopes[s])
    grad += np.einsum("pnu,prnu->pr", chat[:, :, None] * v, WdB[back])
    grad_D = np.einsum("pru,pu->pr", dD[m, :, o, :], scenarios.value(s, t))
    return grad.real + grad_D
