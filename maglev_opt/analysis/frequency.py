"""The loop gain L(jw) e^{-jwT} of a batch of rational loops with an exact delay: its Ms peaks, gain and phase
crossovers refined by Newton's method, the margins they give, and their derivatives in the loops' matrices.

L(jw) = (c^T (jw I - A)^-1 b + d) e^{-jwT} is analytic in w, so every feature of the margins is a root or a stationary
point of a smooth function of w: |L| = 1 (a gain crossover: phase and delay margins), Im L = 0 with Re L < 0 (a phase
crossover: gain margins), d|1 + L|^2/dw = 0 (a local peak of |S| = 1/|1 + L|). A dense scan (log-spaced, and linear
where the delay turns the phase) brackets each one; a safeguarded Newton iteration on the modal form of L finds it; its
value is then computed by a direct complex solve (independent of the eigendecomposition). The derivative of a feature
in the loop's matrices (the tuner's rows) is taken at its own frequency, through the implicit function where the
frequency moves with the design (crossovers), or at fixed frequency where it is stationary (a peak of |S|).

Conventions (unsigned phase margin, a margin that does not exist is the limit it stands for) are those of
:mod:`.robustness`, whose :func:`~.robustness.margins` is this module applied to one loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..linalg import balancing_batch
from .modal import HalfSpectrum

__all__ = ["FrequencyFeatures", "LoopGains", "features", "margins", "margins_table"]

#: Points per decade of the log scan, and the largest turn of the delay's phase between two scan points [rad].
POINTS_PER_DECADE = 200
DELAY_PHASE_STEP = 0.2
#: |L| below this is too small to cross -1's neighbourhood: the scan stops where L stays below it.
SMALL_GAIN = 0.05


@dataclass(frozen=True)
class LoopGains:
    """A batch of SISO loop gains L = c^T (sI - A)^-1 b + d (conventional sign: the loop is stable as 1 + L), each in
    series with the exact delay ``delay`` (the same for all), with their modal forms for the scans and Newton steps."""

    A: np.ndarray  # (M, n, n)
    b: np.ndarray  # (M, n)
    c: np.ndarray  # (M, n)
    d: np.ndarray  # (M,)
    delay: float
    poles: np.ndarray  # (M, n) complex
    residues: np.ndarray  # (M, n) complex
    scale: np.ndarray | None = None  # (M, n) the power-of-two balancing of the modal form (reusable nearby)
    #: The modal form is used where its eigenvectors are well conditioned (the tuner's loops); a loop whose are not (a
    #: chain of Pade sections: residues of 1e20 that cancel) is evaluated by direct solves instead.
    modal_ok: bool = True

    COND_LIMIT = 1e6

    @classmethod
    def of(cls, A, b, c, d, delay: float = 0.0, scale: np.ndarray | None = None) -> LoopGains:
        A = np.asarray(A, dtype=float)
        b, c, d = np.asarray(b, dtype=float), np.asarray(c, dtype=float), np.asarray(d, dtype=float).reshape(len(A))
        s = scale if scale is not None and scale.shape == A.shape[:2] else balancing_batch(A)
        poles, V = np.linalg.eig(A / s[:, :, None] * s[:, None, :])
        Vinv = np.linalg.inv(V)
        cond = np.abs(V).sum(axis=1).max(axis=1) * np.abs(Vinv).sum(axis=1).max(axis=1)
        W = V * s[:, :, None]
        residues = np.einsum("mn,mnk->mk", c, W) * np.einsum("mkn,mn->mk", Vinv / s[:, None, :], b)
        return cls(A, b, c, d, float(delay), poles, residues, s, bool(np.all(cond < cls.COND_LIMIT)))

    @classmethod
    def from_state_spaces(cls, loops, delay: float = 0.0) -> LoopGains:
        """From SISO :class:`~maglev_opt.model.closed_loop.StateSpace` loop gains (same state count)."""
        return cls.of(np.stack([x.A for x in loops]), np.stack([x.B[:, 0] for x in loops]), np.stack([x.C[0] for x in loops]),
                      np.array([x.D[0, 0] for x in loops]), delay)

    def __len__(self) -> int:
        return len(self.d)

    def modal(self, model: np.ndarray, omega: np.ndarray):
        """L, dL/dw, d2L/dw2 per entry (model[i], omega[i]) from the modal form (for scans and Newton steps), or by
        direct solves where the modal form is ill conditioned: G' = -j c R^2 b, G'' = -2 c R^3 b, R = (jw - A)^-1."""
        if self.modal_ok:
            p, r = self.poles[model], self.residues[model]
            z = 1.0 / (1j * omega[:, None] - p)  # (P, n)
            G = (r * z).sum(axis=1) + self.d[model]
            G1 = (-1j * r * z * z).sum(axis=1)
            G2 = (-2.0 * r * z ** 3).sum(axis=1)
        else:
            n = self.A.shape[1]
            K = 1j * omega[:, None, None] * np.eye(n)[None] - self.A[model]
            x1 = np.linalg.solve(K, self.b[model][:, :, None].astype(complex))
            x2 = np.linalg.solve(K, x1)
            x3 = np.linalg.solve(K, x2)
            c = self.c[model]
            G = np.einsum("pn,pn->p", c, x1[:, :, 0]) + self.d[model]
            G1 = -1j * np.einsum("pn,pn->p", c, x2[:, :, 0])
            G2 = -2.0 * np.einsum("pn,pn->p", c, x3[:, :, 0])
        T = self.delay
        e = np.exp(-1j * omega * T)
        return G * e, (G1 - 1j * T * G) * e, (G2 - 2j * T * G1 - T * T * G) * e

    @cached_property
    def _scan_form(self) -> tuple:
        """The modal form as real sections for :meth:`grid`: c / (s - p) per real pole, (A s - B) / (s^2 - 2 sigma s + q)
        per conjugate pair (A = 2 Re r, B = 2 Re(r conj p), sigma = Re p, q = |p|^2; the pair's residues are
        conjugates to rounding). At s = jw each is a combination of 1 / (p^2 + w^2), resp. 1 / D and w^2 / D with
        D = (q - w^2)^2 + 4 sigma^2 w^2, with fixed coefficients for Re L and Im L / w: (p2, q, s2, coefficients),
        each model padded to the widest with zero coefficients."""
        half = HalfSpectrum.of(self.poles)
        r = self.residues
        first = np.take_along_axis(r, half.index, axis=1)
        second = np.take_along_axis(r, np.minimum(half.index + 1, r.shape[1] - 1), axis=1)
        p = half.lam

        def packed(mask, *values):
            # Each model's entries of ``mask`` first, padded with ``pad`` where a model has fewer.
            width = int(mask.sum(axis=1).max()) if mask.size else 0
            order = np.argsort(~mask, axis=1, kind="stable")[:, :width]
            valid = np.take_along_axis(mask, order, axis=1)
            return [np.where(valid, np.take_along_axis(v, order, axis=1), pad) for v, pad in values]

        c, pole = packed(half.kept & ~half.paired, (first.real, 0.0), (p.real, 1.0))
        A, B, sigma, q = packed(half.paired, ((first + second).real, 0.0), ((first * np.conj(p) + second * p).real, 0.0),
                                (p.real, 1.0), (p.real ** 2 + p.imag ** 2, 1.0))
        # Re c / (jw - p) = -c p / (p^2 + w^2), Im = -c w / (p^2 + w^2); for a pair Re = (-B q + (B - 2 A sigma) w^2) / D,
        # Im = w (A q - 2 B sigma - A w^2) / D.
        coefficients = np.concatenate([np.stack([-c * pole, -c], axis=2), np.stack([-B * q, A * q - 2.0 * B * sigma], axis=2),
                                       np.stack([B - 2.0 * A * sigma, -A], axis=2)], axis=1)
        return pole ** 2, q, 4.0 * sigma ** 2, coefficients

    def grid(self, model: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """L on a grid for each model: (len(model), len(omega)), from the modal form in real sections
        (:attr:`_scan_form`: one real matrix product), or direct solves where it is ill conditioned (:meth:`modal`)."""
        if self.modal_ok:
            p2, q, s2, coefficients = (v[model] for v in self._scan_form)
            w2 = (omega * omega)[None, :, None]
            nr, npair = p2.shape[1], q.shape[1]
            parts = np.empty((len(model), len(omega), 2))  # Re L and Im L / w without the feedthrough
            # A block of loops at a time: the scan of a screen's hundreds of loops would touch 50 MB of fresh memory.
            step = max(1, 2 ** 18 // max(1, len(omega) * (nr + 2 * npair)))
            for a in range(0, len(model), step):
                b = slice(a, a + step)
                basis = np.empty((len(p2[b]), len(omega), nr + 2 * npair))
                np.reciprocal(p2[b][:, None, :] + w2, out=basis[:, :, :nr])
                np.reciprocal((q[b][:, None, :] - w2) ** 2 + s2[b][:, None, :] * w2, out=basis[:, :, nr:nr + npair])
                np.multiply(basis[:, :, nr:nr + npair], w2, out=basis[:, :, nr + npair:])
                np.matmul(basis, coefficients[b], out=parts[b])
            G = parts[..., 0] + 1j * omega[None, :] * parts[..., 1] + self.d[model][:, None]
        else:
            n = self.A.shape[1]
            K = 1j * omega[None, :, None, None] * np.eye(n)[None, None] - self.A[model][:, None]
            rhs = np.broadcast_to(self.b[model][:, None, :, None], K.shape[:3] + (1,)).astype(complex)
            x = np.linalg.solve(K, rhs)[..., 0]
            G = np.einsum("mn,mwn->mw", self.c[model], x) + self.d[model][:, None]
        return G * np.exp(-1j * omega * self.delay)[None, :]

    def exact(self, model: np.ndarray, omega: np.ndarray, delay: bool = True):
        """L per entry by a direct complex solve (independent of the eigendecomposition), with (x, y) = ((jw - A)^-1 b,
        (jw - A)^-T c) for the derivatives; ``delay`` False gives the rational loop alone."""
        n = self.A.shape[1]
        K = 1j * omega[:, None, None] * np.eye(n)[None] - self.A[model]
        x = np.linalg.solve(K, self.b[model][:, :, None].astype(complex))[:, :, 0]
        y = np.linalg.solve(np.swapaxes(K, 1, 2), self.c[model][:, :, None].astype(complex))[:, :, 0]
        G = np.einsum("pn,pn->p", self.c[model], x) + self.d[model]
        e = np.exp(-1j * omega * self.delay) if delay else np.ones(len(omega))
        return G * e, x, y, e


@dataclass(frozen=True)
class FrequencyFeatures:
    """Every refined feature of a batch of loop gains: local peaks of |S|, gain crossovers, phase crossovers.

    Each is a pair of arrays (model index, frequency [rad/s]); ``L_*`` hold L e^{-jwT} there (direct solve);
    ``covered`` per model says the scan reached far enough that nothing beyond it changes Ms or a margin.
    """

    peak_model: np.ndarray
    peak_omega: np.ndarray
    peak_L: np.ndarray
    cross_model: np.ndarray
    cross_omega: np.ndarray
    cross_L: np.ndarray
    cross_L_rational: np.ndarray
    phase_model: np.ndarray
    phase_omega: np.ndarray
    phase_L: np.ndarray
    d: np.ndarray  # (M,) feedthrough
    delay: float
    w_max: np.ndarray  # (M,) where the scan ended


def _scan_omega(loops: LoopGains, w_min: float, w_max: float, coarse: float = 1.0) -> np.ndarray:
    decades = max(math.log10(w_max / w_min), 1e-3)
    omega = np.logspace(math.log10(w_min), math.log10(w_max), int(math.ceil(decades * POINTS_PER_DECADE / coarse)) + 1)
    if loops.delay > 0:
        step = coarse * DELAY_PHASE_STEP / loops.delay
        omega = np.union1d(omega, np.arange(step, w_max, step))
    return omega


def _upper_frequency(loops: LoopGains, w_min: float) -> float:
    """A frequency beyond which |L| < SMALL_GAIN on every loop: |L| <= |d| + sum |r_k| / (w - |p_k|) there; where the
    modal form is ill conditioned (its residues cancel), ten times the last frequency of a log scan to 1000 times the
    largest pole where |L| reaches SMALL_GAIN."""
    reach = np.abs(loops.poles).max()
    dmax = np.abs(loops.d).max()
    if dmax >= SMALL_GAIN:  # a feedthrough keeps |L| up: scan well past the poles
        return max(1e3 * max(reach, w_min), 10 * w_min)
    if not loops.modal_ok:
        w = np.logspace(math.log10(w_min), math.log10(max(1e3 * reach, 10 * w_min)), 400)
        big = np.flatnonzero(np.abs(loops.grid(np.arange(len(loops)), w)).max(axis=0) >= SMALL_GAIN)
        return float(10 * w[big[-1]]) if len(big) else float(10 * w_min)
    total = np.abs(loops.residues).sum(axis=1).max()
    return float(max(reach + total / (SMALL_GAIN - dmax), 10 * w_min, 2 * reach))


def _newton(fun, model, lo, hi, x0, iterations: int = 40):
    """Root of g in [lo, hi] per entry (g changes sign on the bracket), Newton safeguarded by bisection; fun(model, w)
    returns (g, g'). An entry is done when its Newton step is below 4e-16 of x (a root to rounding: the safeguard
    must not bisect away from it) or its bracket is that narrow; only the others are evaluated again."""
    a, b = lo.copy(), hi.copy()
    ga, _ = fun(model, a)
    x = x0.copy()
    live = np.arange(len(x))
    for _ in range(iterations):
        xl, al, bl, gal = x[live], a[live], b[live], ga[live]
        g, g1 = fun(model[live], xl)
        same = np.sign(g) == np.sign(gal)
        al, gal = np.where(same, xl, al), np.where(same, g, gal)
        bl = np.where(same, bl, xl)
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = xl - g / g1
        done = (np.abs(newton - xl) <= 4e-16 * np.abs(xl)) | (np.abs(bl - al) <= 4e-16 * np.abs(xl))
        ok = np.isfinite(newton) & (newton > np.minimum(al, bl)) & (newton < np.maximum(al, bl))
        x[live] = np.where(done, xl, np.where(ok, newton, 0.5 * (al + bl)))
        a[live], b[live], ga[live] = al, bl, gal
        live = live[~done]
        if not len(live):
            break
    return x


def _refine_peaks(loops: LoopGains, model, lo, hi, x0, iterations: int = 40):
    """Local minima of |1 + L|^2 inside [lo, hi] per entry: Newton on its derivative, safeguarded by bisection."""
    def derivative(m, w):
        L, L1, L2 = loops.modal(m, w)
        f1 = 2.0 * np.real(np.conj(1.0 + L) * L1)
        f2 = 2.0 * (np.abs(L1) ** 2 + np.real(np.conj(1.0 + L) * L2))
        return f1, f2

    f_lo, _ = derivative(model, lo)
    f_hi, _ = derivative(model, hi)
    bracketed = (f_lo < 0) & (f_hi > 0)
    out = x0.copy()
    if bracketed.any():
        i = np.flatnonzero(bracketed)
        out[i] = _newton(derivative, model[i], lo[i], hi[i], x0[i], iterations)
    # Unbracketed (a minimum at an end of its bracket): the better end.
    j = np.flatnonzero(~bracketed)
    if len(j):
        ends = np.stack([lo[j], hi[j], x0[j]])
        vals = np.stack([np.abs(1.0 + loops.modal(model[j], e)[0]) for e in ends])
        out[j] = ends[np.argmin(vals, axis=0), np.arange(len(j))]
    return out


def _phase_crossovers(loops: LoopGains, models: np.ndarray, omega: np.ndarray, L: np.ndarray, imaginary):
    """Refined phase crossovers with Re L < 0 of the loops ``models`` on the scan ``omega`` (L on it: (len(models), W))."""
    qm, qk = np.nonzero((np.diff(np.sign(L.imag), axis=1) != 0) & ((L.real[:, :-1] < 0) | (L.real[:, 1:] < 0)))
    if not len(qk):
        return np.zeros(0, dtype=int), np.zeros(0)
    qm = np.asarray(models)[qm]
    w = _newton(imaginary, qm, omega[qk], omega[qk + 1], 0.5 * (omega[qk] + omega[qk + 1]))
    keep = loops.exact(qm, w)[0].real < 0
    return qm[keep], w[keep]


def features(loops: LoopGains, w_min: float = 1e-2, w_max: float | None = None, coarse: float = 1.0,
             phase_crossovers: bool = True) -> FrequencyFeatures:
    """Scan every loop on one grid from ``w_min`` to where |L| stays below :data:`SMALL_GAIN` (or ``w_max``) and refine
    every local peak of |S|, every gain crossover and every phase crossover with Re L < 0. ``coarse`` > 1 thins the
    scan by that factor (a screen of many designs ranks them; it does not judge them)."""
    M = len(loops)
    top = w_max or _upper_frequency(loops, w_min)
    omega = _scan_omega(loops, w_min, top, coarse)
    models = np.arange(M)
    L = loops.grid(models, omega)  # (M, W)
    mag = np.abs(L)
    # Local minima of |1 + L| (peaks of |S|) within 10 % of each model's smallest: the largest peak is among them.
    f = np.abs(1.0 + L)
    interior = (f[:, 1:-1] <= f[:, :-2]) & (f[:, 1:-1] <= f[:, 2:])
    interior &= f[:, 1:-1] <= 1.1 * f.min(axis=1, keepdims=True)
    pm, pk = np.nonzero(interior)
    pk = pk + 1
    peak_omega = _refine_peaks(loops, pm, omega[pk - 1], omega[pk + 1], omega[pk]) if len(pk) else np.zeros(0)
    # The ends of the scan are candidates too (|S| may be largest at w_min, or approach 1 / |1 + d| at high frequency).
    ends_m = np.concatenate([models, models])
    ends_w = np.concatenate([np.full(M, omega[0]), np.full(M, omega[-1])])
    peak_model = np.concatenate([pm, ends_m])
    peak_omega = np.concatenate([peak_omega, ends_w])

    def magnitude(m, w):
        Lw, L1, _ = loops.modal(m, w)
        return np.abs(Lw) ** 2 - 1.0, 2.0 * np.real(np.conj(Lw) * L1)

    cm, ck = np.nonzero(np.diff(np.sign(mag - 1.0), axis=1) != 0)
    cross_omega = _newton(magnitude, cm, omega[ck], omega[ck + 1], 0.5 * (omega[ck] + omega[ck + 1])) if len(ck) else np.zeros(0)

    def imaginary(m, w):
        Lw, L1, _ = loops.modal(m, w)
        return Lw.imag, L1.imag

    qm, phase_omega = _phase_crossovers(loops, models, omega, L, imaginary) if phase_crossovers else (np.zeros(0, int), np.zeros(0))
    top_w = np.full(M, omega[-1])
    if phase_crossovers and loops.delay > 0:
        # Behind a delay the phase keeps turning: a loop with no phase crossover above gain 1 in the scan has one beyond
        # it (where |L| < SMALL_GAIN, a factor above 1 / SMALL_GAIN). Scan on, a decade at a time, until it is found.
        for _ in range(4):
            factors = 1.0 / np.abs(loops.exact(qm, phase_omega)[0].real) if len(qm) else np.zeros(0)
            lacking = np.setdiff1d(models, qm[factors > 1.0])
            if not len(lacking):
                break
            band = _scan_omega(loops, top_w[lacking].min(), 10.0 * top_w[lacking].max(), 1.0)
            more_m, more_w = _phase_crossovers(loops, lacking, band, loops.grid(lacking, band), imaginary)
            qm, phase_omega = np.concatenate([qm, more_m]), np.concatenate([phase_omega, more_w])
            top_w[lacking] = band[-1]
    return FrequencyFeatures(peak_model, peak_omega, loops.exact(peak_model, peak_omega)[0],
                             cm, cross_omega, loops.exact(cm, cross_omega)[0], loops.exact(cm, cross_omega, delay=False)[0],
                             qm, phase_omega, loops.exact(qm, phase_omega)[0], loops.d.copy(), loops.delay, top_w)


def _first_per_model(model: np.ndarray, M: int, *keys: np.ndarray) -> np.ndarray:
    """Per model, the index of its entry that comes first by ``keys`` (the first key first; then the first index),
    -1 where it has none."""
    order = np.lexsort(tuple(reversed(keys)) + (model,))
    first = np.ones(len(order), dtype=bool)
    first[1:] = model[order][1:] != model[order][:-1]
    out = np.full(M, -1)
    out[model[order][first]] = order[first]
    return out


def margins(found: FrequencyFeatures, M: int) -> dict:
    """Per model, as arrays (M,): Ms and its frequency, phase margin and its crossover, delay margin, gain margins
    (both sides) and the exact delay's stability premise (None without a delay): the figures of :func:`margins_table`,
    for every model at once (a screen of hundreds of loops)."""
    s = 1.0 / np.abs(1.0 + found.peak_L)
    k = _first_per_model(found.peak_model, M, -s)  # every model has its scan's ends among its peaks
    angle = np.angle(found.cross_L)
    pms = math.pi - np.abs(angle)
    dms = ((angle + math.pi) % (2 * math.pi)) / found.cross_omega
    j = _first_per_model(found.cross_model, M, pms, found.cross_omega)  # the smallest margin, the lowest crossover of a tie
    has = j >= 0
    phase_margin, crossover = np.full(M, math.inf), np.full(M, math.nan)  # no gain crossover: no phase margin to lose
    phase_margin[has], crossover[has] = pms[j[has]], found.cross_omega[j[has]]
    delay_margin = np.full(M, math.inf)
    np.minimum.at(delay_margin, found.cross_model, dms)
    factors = 1.0 / np.abs(found.phase_L.real)
    upper, lower = np.full(M, math.inf), np.zeros(M)
    np.minimum.at(upper, found.phase_model[factors > 1.0], factors[factors > 1.0])
    np.maximum.at(lower, found.phase_model[factors < 1.0], factors[factors < 1.0])
    d = found.d
    with np.errstate(divide="ignore"):
        kd = 1.0 / np.abs(d)
    reaches = (d < 0) | ((d != 0) & (found.delay > 0))  # L(j inf) = d (e^{-jwT}) reaches the negative axis at gain 1/|d|
    upper = np.where(reaches & (kd > 1), np.minimum(upper, kd), upper)
    lower = np.where(reaches & (kd < 1), np.maximum(lower, kd), lower)
    stable = None
    if found.delay > 0:
        premise = ((np.angle(found.cross_L_rational) + math.pi) % (2 * math.pi)) / found.cross_omega > found.delay
        stable = np.bincount(found.cross_model[~premise], minlength=M) == 0
    return {"Ms": s[k], "Ms_frequency": found.peak_omega[k], "gain_margin_lower": lower, "gain_margin_upper": upper,
            "phase_margin": phase_margin, "crossover_frequency": crossover,
            "delay_margin": delay_margin, "stable_with_delay": stable}


def margins_table(found: FrequencyFeatures, M: int) -> list[dict]:
    """Per model: Ms (and its frequency), phase margin and its crossover, delay margin, gain margins (both sides),
    the crossovers and phase crossovers, and the exact delay's stability premise (the :mod:`.robustness` convention)."""
    figures = margins(found, M)
    crossovers = _sorted_per_model(found.cross_model, found.cross_omega, M)
    phase = _sorted_per_model(found.phase_model, found.phase_omega, M)
    stable = figures["stable_with_delay"]
    out = []
    for i in range(M):
        out.append({"Ms": float(figures["Ms"][i]), "Ms_frequency": float(figures["Ms_frequency"][i]),
                    "gain_margin_lower": float(figures["gain_margin_lower"][i]), "gain_margin_upper": float(figures["gain_margin_upper"][i]),
                    "phase_margin": float(figures["phase_margin"][i]), "crossover_frequency": float(figures["crossover_frequency"][i]),
                    "delay_margin": float(figures["delay_margin"][i]), "gain_crossovers": crossovers[i], "phase_crossovers": phase[i],
                    "delay": float(found.delay), "stable_with_delay": None if stable is None else bool(stable[i])})
    return out


def _sorted_per_model(model: np.ndarray, omega: np.ndarray, M: int) -> list[tuple[float, ...]]:
    """Each model's frequencies, sorted."""
    order = np.lexsort((omega, model))
    ends = np.searchsorted(model[order], np.arange(M + 1))
    values = omega[order].tolist()
    return [tuple(values[a:b]) for a, b in zip(ends[:-1], ends[1:])]
