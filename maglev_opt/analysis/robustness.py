"""The one frequency response and the one set of margins of the tool: Ms, gain margins (both sides), phase, delay.

The loop is broken at the magnet's ampere-turns (closed_loop.loop_gain_function).
The tuner's check, the robustness stage, the reports, the sweep and the vehicle
all call :func:`margins` (``robustness`` is the same function) and
:func:`frequency_response`, so one design gets one set of numbers everywhere.

Convention of :func:`margins`
-----------------------------
- Ms is the largest local peak of |S| = 1/|1 + L(jw) e^{-jwT}|, every peak of a dense
  scan refined by Newton's method (:mod:`.frequency`; the H-infinity norm by Hamiltonian
  bisection, :mod:`.hinf`, agrees on rational loops: the tests hold them together).
- The margins come from the same scan (log-spaced from 1e-2 rad/s, linear where the
  delay turns the phase, to where |L| stays below 0.05) with every crossing refined.
- The phase margin is unsigned: the angle from -1 to L(jw) at the gain crossover,
  pi - |arg L| in [0, pi], the smallest over all crossovers. The delay margin is
  the smallest positive extra delay that rotates a crossover onto -1 (it takes
  the side of -1 into account, which the unsigned phase margin does not).
- A margin that does not exist is the limit it stands for, never None: no gain
  crossover gives phase and delay margins of inf; no destabilizing gain above 1
  gives an upper gain margin of inf, none below 1 a lower gain margin of 0.
  JSON writes inf as null (results.finite).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import scipy.linalg
import scipy.optimize

from ..model.closed_loop import StateSpace
from ..model.sampled import DiscreteStateSpace
from ..results import si, units_of


def sensitivity(loop: StateSpace) -> StateSpace:
    """State-space of S = (1 + L)^-1 from a SISO loop gain L (unit negative feedback)."""
    d = 1.0 + loop.D[0, 0]
    A = loop.A - loop.B @ loop.C / d
    return StateSpace(A, loop.B / d, -loop.C / d, np.array([[1.0 / d]]), loop.state_names, ("r",), ("e",))


def frequency_response(system: StateSpace, omega) -> np.ndarray:
    """C (jw I - A)^-1 B + D on a grid, shape (n_outputs, n_inputs, len(omega)).

    One batched complex solve (no eigenvectors: they are ill-conditioned near a cancellation).
    """
    omega = np.atleast_1d(np.asarray(omega, dtype=float))
    n = system.A.shape[0]
    lhs = 1j * omega[:, None, None] * np.eye(n)[None] - system.A[None]
    rhs = np.broadcast_to(system.B.astype(complex), (len(omega),) + system.B.shape)
    return np.moveaxis(system.C @ np.linalg.solve(lhs, rhs) + system.D, 0, -1)


def loop_response(loop: StateSpace, omega, delay: float = 0.0) -> np.ndarray:
    """L(jw) e^{-jw delay} of a SISO loop gain on a grid (:func:`frequency_response`, its one entry);
    ``delay`` is an exact delay in series with the rational loop ``loop``."""
    omega = np.atleast_1d(np.asarray(omega, dtype=float))
    return frequency_response(loop, omega)[0, 0] * np.exp(-1j * omega * delay)


@dataclass(frozen=True)
class Robustness:
    Ms: float = si("1")
    Ms_frequency: float = si("rad/s")
    gain_margin_lower: float = si("1")  # the loop still stable with L scaled down to this factor (< 1); 0 if none
    gain_margin_upper: float = si("1")  # ... scaled up to this factor (> 1); inf if none
    phase_margin: float = si("rad")  # pi - |arg L| in [0, pi], smallest over all gain crossovers; inf if none
    crossover_frequency: float = si("rad/s")  # of the phase margin; nan if none
    delay_margin: float = si("s")  # smallest extra delay that destabilizes; inf if none
    gain_crossovers: tuple = si("rad/s")
    phase_crossovers: tuple = si("rad/s")
    delay: float = si("s", 0.0)  # the exact delay e^{-sT} in series with the rational loop (0: the loop as given)
    # With an exact delay: the loop is stable iff its delay-free closed loop is (the caller's check) and no
    # crossover reaches -1 within the delay (retarded type: roots cross the axis only there). None without delay.
    stable_with_delay: bool | None = si("1", None)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["phase_margin_deg"] = math.degrees(self.phase_margin)
        d["gain_crossovers"] = list(self.gain_crossovers)
        d["phase_crossovers"] = list(self.phase_crossovers)
        return d


ROBUSTNESS_UNITS = units_of(Robustness) | {"phase_margin_deg": "deg"}


def _refine_roots(f, omega: np.ndarray, values: np.ndarray) -> list[float]:
    roots = []
    for k in np.nonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)[0]:
        roots.append(scipy.optimize.brentq(f, omega[k], omega[k + 1], xtol=1e-12 * omega[k], rtol=1e-14))
    return roots


def _crossing_margins(one, omega: np.ndarray, L: np.ndarray, extra_phase_crossovers=()):
    """Gain crossovers, phase and delay margins, phase crossovers and gain margins of a discrete loop's response.

    ``one(w)`` evaluates the loop at one frequency, ``L`` is it on the grid ``omega``.
    Returns (crossings, phase_margin, w_pm, delay_margin, phase_crossovers, lower, upper).
    """
    crossings = _refine_roots(lambda w: abs(one(w)) - 1.0, omega, np.abs(L) - 1.0)
    phase_margin, w_pm, delay_margin = math.inf, math.nan, math.inf
    for w in crossings:
        # Phase margin at this crossing: angle from -1 to L(jw), in [0, pi].
        pm = math.pi - abs(np.angle(one(w)))
        if pm < phase_margin:
            phase_margin, w_pm = pm, w
        # Extra delay tau rotates L by -w tau; the smallest positive rotation that reaches -1.
        rotation = (np.angle(one(w)) + math.pi) % (2 * math.pi)
        delay_margin = min(delay_margin, rotation / w)
    # Phase crossovers: Im L = 0 with Re L < 0, where a gain change of 1/|L| reaches -1.
    phase_x = [w for w in _refine_roots(lambda w: one(w).imag, omega, L.imag) if one(w).real < 0]
    phase_x += list(extra_phase_crossovers)
    factors = sorted(1.0 / abs(one(w).real) for w in phase_x)
    upper = min((k for k in factors if k > 1.0), default=math.inf)
    lower = max((k for k in factors if k < 1.0), default=0.0)
    return crossings, phase_margin, w_pm, delay_margin, phase_x, lower, upper


def margins(loop: StateSpace, w_min: float = 1e-2, w_max: float | None = None, delay: float = 0.0) -> Robustness:
    """Ms and every margin of a loop gain whose closed loop is stable (Nyquist: the caller checks stability).

    The convention (absent margins, unsigned phase margin) is the module docstring's. With ``delay`` > 0 the loop is
    ``loop`` times the exact e^{-sT}. Every figure is a feature of L(jw) e^{-jwT} found on a dense scan and refined
    by Newton's method, its value by a direct complex solve (:mod:`.frequency`, the tuner's rows and the pure check
    read the same); ``stable_with_delay`` says whether a crossover of ``loop`` reaches -1 within the delay.
    """
    from .frequency import LoopGains, features, margins_table

    r = margins_table(features(LoopGains.from_state_spaces([loop], delay), w_min=w_min, w_max=w_max), 1)[0]
    return Robustness(r["Ms"], r["Ms_frequency"], r["gain_margin_lower"], r["gain_margin_upper"], r["phase_margin"],
                      r["crossover_frequency"], r["delay_margin"], r["gain_crossovers"], r["phase_crossovers"], r["delay"],
                      r["stable_with_delay"])


class _HessenbergResponse:
    """G(z) = C (z I - A)^-1 B + D of a SISO system, evaluated on many z from one Hessenberg form A = Q H Q^T.

    (z I - H) is upper Hessenberg: Gaussian elimination with partial pivoting between adjacent rows factors it,
    P (z I - H) = L U, in O(n^2), vectorized over the frequencies (Laub's method), where a dense complex LU per
    frequency is O(n^3) and was most of the sample-rate sweep. G = c^T U^-1 (L^-1 P b) takes v = U^-T c by forward
    substitution as each row of U is made, so U is never stored. Backward stable like the direct solve (no
    eigenvectors: they are ill-conditioned near a cancellation, and the delay's shift register is a Jordan block);
    tests/test_sampled_fast.py holds it to the direct solve and to a 200-bit evaluation (python-flint).
    """

    #: Up to this many points, one LAPACK solve per point (see __call__).
    FEW = 8

    def __init__(self, system: StateSpace):
        # Balanced first (T: a permutation times powers of 2, exact): the loop's states span many orders of magnitude
        # (metres to ampere-turns), and an orthogonal Q mixing them unbalanced loses the small ones' digits (1e-7 relative
        # at 16 kHz, against 1e-14 for the direct solve).
        balanced, T = scipy.linalg.matrix_balance(np.asarray(system.A, dtype=float))
        H, Q = scipy.linalg.hessenberg(balanced, calc_q=True)
        self.H = np.triu(H, -1)  # exactly Hessenberg (hessenberg() leaves rounding-level entries below the subdiagonal)
        self.b = Q.T @ np.linalg.solve(T, np.asarray(system.B, dtype=float)[:, 0])
        self.c = np.asarray(system.C, dtype=float)[0] @ T @ Q
        self.d = float(system.D[0, 0])

    def __call__(self, z) -> np.ndarray:
        """G at each point of ``z`` (complex, any length)."""
        z = np.atleast_1d(np.asarray(z, dtype=complex))
        H, b, c, n, F = self.H, self.b, self.c, self.H.shape[0], len(z)
        if F <= self.FEW:
            # LAPACK's LU of the same Hessenberg matrix makes the same pivot choices (the rows below k+1 stay exactly
            # zero in column k), without n steps of array overhead: a root finder's single points cost a tenth
            lhs = z[:, None, None] * np.eye(n) - H
            return np.linalg.solve(lhs, np.broadcast_to(b.astype(complex), (F, n))[..., None])[..., 0] @ c + self.d
        row = np.empty((n, F), dtype=complex)  # the pivot row carried down (columns k: are live at step k)
        row[:] = -H[0][:, None]
        row[0] += z
        rhs = np.full(F, b[0], dtype=complex)
        acc = np.zeros((n, F), dtype=complex)  # sum over the finished rows j of U[j, :] v_j
        G = np.full(F, self.d, dtype=complex)
        for k in range(n - 1):
            nxt = np.empty((n - k, F), dtype=complex)  # row k+1 of z I - H, from column k (zeros before it)
            nxt[:] = -H[k + 1, k:][:, None]
            nxt[1] += z
            nrhs = np.full(F, b[k + 1], dtype=complex)
            p, prhs, q, qrhs = row[k:], rhs, nxt, nrhs
            swap = np.abs(nxt[0]) > np.abs(p[0])
            if swap.any():
                p, q = np.where(swap, nxt, p), np.where(swap, p, nxt)
                prhs, qrhs = np.where(swap, nrhs, rhs), np.where(swap, rhs, nrhs)
            v = (c[k] - acc[k]) / p[0]  # p is row k of U
            acc[k + 1:] += v * p[1:]
            G += v * prhs
            factor = q[0] / p[0]
            row[k + 1:] = q[1:] - factor * p[1:]
            rhs = qrhs - factor * prhs
        return G + (c[n - 1] - acc[n - 1]) / row[n - 1] * rhs


def discrete_frequency_response(system: DiscreteStateSpace, omega: np.ndarray) -> np.ndarray:
    """C (e^{jwT} I - A)^-1 B + D for a SISO discrete system on a grid (:class:`_HessenbergResponse`)."""
    omega = np.atleast_1d(np.asarray(omega, dtype=float))
    return _HessenbergResponse(system)(np.exp(1j * omega * system.dt))


def discrete_margins(loop: DiscreteStateSpace, w_min: float = 1e-2, points: int = 4000) -> Robustness:
    """Ms and margins of a discrete loop gain whose closed loop is stable, from L(e^{jwT}) up to the Nyquist frequency.

    The delay margin is the smallest extra delay that rotates L onto -1 at a gain crossover, as for a
    continuous loop; for an extra delay of whole samples it is exact (such a delay is e^{-jwnT}).
    """
    nyquist = math.pi / loop.dt
    omega = np.logspace(math.log10(w_min), math.log10(nyquist), points)
    omega[-1] = nyquist
    response = _HessenbergResponse(loop)  # one reduction for the grid and every refinement
    L = response(np.exp(1j * omega * loop.dt))

    def one(w: float) -> complex:
        return response(np.exp(1j * np.array([w]) * loop.dt))[0]

    S = np.abs(1.0 / (1.0 + L))
    k = int(np.argmax(S))
    Ms, w_ms = float(S[k]), float(omega[k])
    if 0 < k < len(omega) - 1:
        found = scipy.optimize.minimize_scalar(lambda w: -abs(1.0 / (1.0 + one(w))), bounds=(omega[k - 1], omega[k + 1]),
                                               method="bounded", options={"xatol": 1e-10 * omega[k]})
        if -found.fun > Ms:
            Ms, w_ms = float(-found.fun), float(found.x)
    # L(-1) is real: the Nyquist frequency is a phase crossover when L(-1) < 0
    crossings, phase_margin, w_pm, delay_margin, phase_x, lower, upper = _crossing_margins(
        one, omega, L, extra_phase_crossovers=(nyquist,) if L[-1].real < 0 else ())
    return Robustness(Ms, w_ms, float(lower), float(upper), float(phase_margin), float(w_pm), float(delay_margin),
                      tuple(float(w) for w in crossings), tuple(float(w) for w in phase_x))


#: The same function under the name the tuner and the reports have used.
robustness = margins


#: Frequencies of the Bode and Nyquist plots [rad/s]: well below the integrator corner to past the sensors.
PLOT_OMEGA = np.logspace(-1, 5, 700)


def pade_label(model) -> str:
    """How a loop model holds its delay, for a figure computed on it as it is (the Pade cascade, if any)."""
    s = model.structure
    if model.delay <= 0:
        return "no delay"
    return f"Pade cascade ({s.pade_sections} section{'s' if s.pade_sections != 1 else ''} of order {s.pade_order}) of the {model.delay:g} s delay"


EXACT_DELAY = "exact e^{-jwT} (Nyquist)"


def exact_delay_margins(model, gains, plant=None) -> tuple[Robustness, StateSpace, str] | None:
    """The margins of one design's loop with the exact delay, as the tuner's check computes them.

    The delay-free loop (``model.without_delay``) times e^{-jwT}: its premise, the delay-free closed loop's
    stability, from its poles. Returns (margins, the rational loop they multiply e^{-jwT} with, delay model label),
    falling back to the Pade loop (labelled so) when the delay-free loop is not stable; None when the loop with its
    Pade delay is not stable (margins of an unstable loop mean nothing).
    """
    if model.closed_loop(gains, plant).spectral_abscissa >= 0:
        return None
    if model.delay > 0:
        free = model.without_delay
        if free.closed_loop(gains, plant).spectral_abscissa < 0:
            loop = free.loop_gain(gains, plant)
            return margins(loop, delay=model.delay), loop, EXACT_DELAY
    loop = model.loop_gain(gains, plant)
    return margins(loop), loop, pade_label(model)


@dataclass(frozen=True)
class LoopMargins:
    """The margins of one design's loop on the nominal plant and the L and S curves the figures draw.

    An unstable loop has neither (``status`` "unstable"): margins of an unstable loop mean nothing.
    """

    label: str
    status: str  # "evaluated" | "unstable"
    robustness: Robustness | None = None
    curve: dict | None = field(default=None, repr=False)  # label, omega [rad/s], L and S on PLOT_OMEGA, robustness dict
    delay_model: str | None = None  # how the loop's delay entered the margins (exact e^{-jwT}, or a labelled Pade cascade)

    def to_dict(self) -> dict:
        if self.robustness is None:
            return {"status": self.status}
        return dict(self.robustness.to_dict(), status=self.status, delay_model=self.delay_model)


def design_margins(model, designs: dict) -> dict[str, LoopMargins]:
    """Label -> :class:`LoopMargins` of each design's loop (``designs``: label -> [Ka, Kv, Ki, Kf]), with the exact delay.

    The margins and the L and S curves are the delay-free loop times e^{-jwT} (:func:`exact_delay_margins`), the
    tuner's convention, so the robustness stage and the tuner's check report the same Ms.
    """
    out = {}
    for label, gains in designs.items():
        found = exact_delay_margins(model, gains)
        if found is None:
            out[label] = LoopMargins(label, "unstable")
            continue
        r, loop, how = found
        L = loop_response(loop, PLOT_OMEGA, r.delay)
        curve = {"label": label, "omega": PLOT_OMEGA, "L": L, "S": 1.0 / (1.0 + L),
                 "robustness": dict(r.to_dict(), status="evaluated", delay_model=how)}
        out[label] = LoopMargins(label, "evaluated", r, curve, how)
    return out
