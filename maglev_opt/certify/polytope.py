"""The problem's uncertainty box as a polytope of closed-loop state matrices that provably contains them all.

Why the polytope contains every closed loop of the box
------------------------------------------------------
The loop (model/closed_loop.py) has the force balance ``m a = Kz (x - g) + KIc Ic + Fd``
as its only plant equation, so the plant enters the state matrix only through the
acceleration ``a``:

* Without coil lag and sensor filter the controller's ampere-turns depend on ``a``
  (``e = g - x - Kv v - Ka a`` reaches the coil through the delay's feedthrough
  ``d0 = (-1)^pade_order``, or directly), and solving the algebraic loop gives
  ``a = (Kz (.) + KIc Kf (.) + Fd) / D`` with ``D = m + Kf Ka KIc d0``.
* With a coil lag or a sensor filter the ampere-turns are states, ``a`` is explicit and
  ``D = m``.

Every rate is linear in the states and in ``a`` with coefficients made of gains, loop
constants and, for the coil, ``1/tau``. Hence A is affine in
``theta = (Kz/D, KIc/D)``; when the coil time constant is uncertain ``1/tau`` joins, and
without a sensor filter the coil's rate ``(Kf e_c - coil)/tau`` also carries ``a/tau``, so
``Kz/(D tau)`` and ``KIc/(D tau)`` join as well. :class:`LoopFamily` checks the affine
law against the one closed-loop description at sample points (residual reported).

A normal-conducting magnet's loop (model/closed_loop.py) has ``m a = KIc phi + Fd`` with the flux state phi, so ``a``
is explicit (``D = m``), and its flux rate carries the back-EMF coefficient ``Kz/KIc``: A is affine in
``theta = (KIc/D, Kz/KIc)``.

Each theta component is, on the box, monotone in each of ``m, Kz, KIc, tau`` separately
(``D`` is affine and positive there, which is checked at the corners, and
``d(KIc/D)/dKIc = m/D^2 > 0``), so its extremes over the box are attained at corners.
The theta-box spanned by the corner extremes (widened outward by 1e-12 relative against
rounding) therefore contains theta of every point of the box, the theta-box is the convex
hull of its vertices, and since A is affine in theta every closed-loop matrix of the box
lies in the convex hull of the vertex matrices ``A(theta_v)``. A common Lyapunov matrix
verified on those vertices certifies the whole box, because ``A^T P + P A + 2 alpha P`` is
affine in A.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..model.loop_model import LoopModel
from ..model.magnet import OperatingPoint
from ..model.uncertainty import BOX_PARAMETERS, UncertaintyBox
from .rounding import balanced_norm, vertex_balancing

__all__ = ["BOX_PARAMETERS", "THETA_UNITS", "UncertaintyBox", "LoopPolytope", "LoopFamily"]

_WIDEN = 1e-12  # outward rounding of the theta-box, far above float error of theta
#: SI unit of each parameter a loop's A is affine in (LoopFamily.theta_names).
THETA_UNITS = {"Kz/D": "1/s^2", "KIc/D": "N/(A kg)", "1/tau": "1/s", "Kz/(D tau)": "1/s^3", "KIc/(D tau)": "N/(A kg s)",
               "Kz/KIc": "A/m"}


@dataclass(frozen=True)
class LoopPolytope:
    """Vertex matrices whose convex hull contains the closed loop of every point of a box.

    Attributes
    ----------
    box : UncertaintyBox
        The factor box.
    theta_names : tuple of str
        Names of the parameters A is affine in.
    theta_box : tuple of (float, float)
        Interval of each theta over the box (SI, widened outward).
    vertex_thetas : tuple of tuple
        Theta at each vertex.
    vertices : tuple of numpy.ndarray
        Closed-loop A at each theta-box vertex (only varying thetas span vertices).
    residual : float
        Largest balanced Frobenius distance, over the sample points, between A of the
        one description and the hull point with the same theta (multilinear weights).
    scaling : numpy.ndarray
        Power-of-two balancing of the vertices in which ``residual`` is measured.
    valid : bool
        False if ``D <= 0`` somewhere on the box (then no polytope is claimed).
    denominator : str
        What ``D`` is for this loop.
    """

    box: UncertaintyBox
    theta_names: tuple
    theta_box: tuple
    vertex_thetas: tuple
    vertices: tuple
    residual: float
    scaling: np.ndarray
    valid: bool = True
    denominator: str = "D = m"

    @property
    def varying(self) -> tuple[str, ...]:
        """tuple of str: the thetas whose interval is not a point (they span the vertices)."""
        return tuple(n for n, (a, b) in zip(self.theta_names, self.theta_box) if b > a)

    def to_dict(self) -> dict:
        """Return a JSON-friendly summary (no matrices).

        Returns
        -------
        dict
            ``{theta: {name: [lo, hi]}, n_vertices, vertices: [{theta..., spectral_abscissa}], affinity_residual}``.
        """
        verts = []
        for th, V in zip(self.vertex_thetas, self.vertices):
            d = {n: float(t) for n, t in zip(self.theta_names, th)}
            d["spectral_abscissa"] = float(np.max(np.linalg.eigvals(V).real)) if np.all(np.isfinite(V)) else None
            verts.append(d)
        return {"theta": {n: [float(a), float(b)] for n, (a, b) in zip(self.theta_names, self.theta_box)},
                "n_vertices": len(self.vertices), "vertices": verts,
                "varying": list(self.varying), "denominator": self.denominator,
                "affinity_residual": float(self.residual), "valid": bool(self.valid)}


class LoopFamily:
    """The closed loop of one design over plant factors, and the affine map theta -> A it factors through.

    Parameters
    ----------
    model : LoopModel
        The problem's loop (the one closed-loop description).
    gains : sequence of float
        ``[Ka, Kv, Ki, Kf]`` in SI.
    fit_span : float, optional
        The affine map is identified from the corners of ``[1/fit_span, fit_span]^k``
        around nominal (plus nominal), independent of the box so it is defined everywhere.
    """

    def __init__(self, model: LoopModel, gains: Sequence[float], *, fit_span: float = 1.25):
        self.model = model
        self.gains = [float(g) for g in gains]
        st = model.structure
        Ka, _, _, Kf = self.gains
        algebraic = not st.coil_lag and not st.sensor_filter and not st.normal_conducting
        d0 = (-1.0) ** st.pade_order
        self._c = Kf * Ka * d0 if algebraic else 0.0  # D = m + c KIc
        self.denominator_text = ("D = m + Kf Ka KIc" + (" d0" if st.pade_order else "")) if algebraic else "D = m"
        self._coil = st.coil_lag
        self._coil_products = st.coil_lag and not st.sensor_filter
        self._back_emf = st.normal_conducting  # theta = (KIc/D, Kz/KIc)
        if self._back_emf:
            self.theta_names = ("KIc/D", "Kz/KIc")
        else:
            self.theta_names = ("Kz/D", "KIc/D") + (("1/tau",) if self._coil else ()) + \
                (("Kz/(D tau)", "KIc/(D tau)") if self._coil_products else ())
        self.theta_units = tuple(THETA_UNITS[n] for n in self.theta_names)
        p = model.plant
        self.nominal = {"mass": p.mass, "stiffness": p.stiffness, "current_gain": p.current_gain,
                        "coil_time_constant": model.loop_parameters[0] if self._coil else 0.0}
        self._theta_nominal = self.theta((1.0, 1.0, 1.0, 1.0))
        k = 4 if self._coil else 3
        pts = [(1.0, 1.0, 1.0, 1.0)] + [tuple(c) + (1.0,) * (4 - k) for c in
                                        itertools.product((1.0 / fit_span, fit_span), repeat=k)]
        X = np.array([self._features(self.theta(f)) for f in pts])
        Y = np.array([self.matrix(f).ravel() for f in pts])
        self._coef, *_ = np.linalg.lstsq(X, Y, rcond=None)
        self._n = int(round(np.sqrt(Y.shape[1])))

    # ------------------------------------------------------------------ the loop
    def denominator(self, factors) -> float:
        """``D = m + Kf Ka KIc d0`` (ideal loop) or ``m``, at the given factors."""
        fm, _, fi, _ = factors
        return self.nominal["mass"] * fm + self._c * self.nominal["current_gain"] * fi

    def matrix(self, factors) -> np.ndarray:
        """Closed-loop A at factors (mass, Kz, KIc, tau) from the one closed-loop description."""
        fm, fk, fi, ft = factors
        op = OperatingPoint(self.nominal["mass"] * fm, self.nominal["stiffness"] * fk,
                            self.nominal["current_gain"] * fi, "uncertainty box")
        model = self.model
        if self._coil and ft != 1.0:
            lp = model.loop_parameters
            model = dataclasses.replace(model, loop_parameters=(lp[0] * ft, *lp[1:]))
        return model.closed_loop(self.gains, op).A

    def theta(self, factors) -> np.ndarray:
        """The parameters A is affine in, at factors (SI)."""
        _, fk, fi, ft = factors
        D = self.denominator(factors)
        kz, kic = self.nominal["stiffness"] * fk, self.nominal["current_gain"] * fi
        if self._back_emf:
            return np.array([kic / D, kz / kic])
        th = [kz / D, kic / D]
        if self._coil:
            tau = self.nominal["coil_time_constant"] * ft
            th.append(1.0 / tau)
            if self._coil_products:
                th += [kz / (D * tau), kic / (D * tau)]
        return np.array(th)

    def _features(self, theta) -> np.ndarray:
        return np.concatenate([[1.0], np.asarray(theta) / self._theta_nominal])

    def affine(self, theta) -> np.ndarray:
        """The affine map theta -> A identified from the one description."""
        return (self._features(theta) @ self._coef).reshape(self._n, self._n)

    # ------------------------------------------------------------------ polytope
    def polytope(self, box: UncertaintyBox, *, samples: int = 24, seed: int = 0) -> LoopPolytope:
        """Vertices of the theta-box of ``box`` and the measured distance of true loops from their hull.

        Parameters
        ----------
        box : UncertaintyBox
            Factor box.
        samples : int, optional
            Random interior points (besides the corners and the centre) for the residual.
        seed : int, optional
            Seed of those points.

        Returns
        -------
        LoopPolytope
            ``valid`` is False (vertices NaN) if ``D <= 0`` at a corner.
        """
        corners = box.corners()
        if min(self.denominator(c) for c in corners) <= 0:
            nan = np.full((self._n, self._n), np.nan)
            return LoopPolytope(box, self.theta_names, (), (), (nan,), float("inf"), np.ones(self._n), False,
                                self.denominator_text)
        T = np.array([self.theta(c) for c in corners])
        lo, hi = T.min(axis=0), T.max(axis=0)
        lo, hi = np.where(hi > lo, lo - _WIDEN * np.abs(lo), lo), np.where(hi > lo, hi + _WIDEN * np.abs(hi), hi)
        varying = [i for i in range(len(lo)) if hi[i] > lo[i]]
        thetas, verts = [], []
        for bits in itertools.product((0, 1), repeat=len(varying)):
            th = lo.copy()
            for b, i in zip(bits, varying):
                th[i] = hi[i] if b else lo[i]
            thetas.append(tuple(float(t) for t in th))
            verts.append(self.affine(th) if varying else self.matrix(corners[0]))
        s = vertex_balancing(verts)
        residual = 0.0
        centre = tuple(0.5 * (a + b) for a, b in box.intervals)
        for f in corners + [centre] + box.sample(samples, seed):
            th = self.theta(f)
            t = np.array([(th[i] - lo[i]) / (hi[i] - lo[i]) for i in varying])
            if np.any(t < 0) or np.any(t > 1):
                residual = float("inf")  # theta left its box: the monotonicity argument failed
                break
            hull = np.zeros((self._n, self._n))
            for bits, V in zip(itertools.product((0, 1), repeat=len(varying)), verts):
                w = float(np.prod([tk if b else 1.0 - tk for tk, b in zip(t, bits)]))
                hull += w * V
            residual = max(residual, balanced_norm(self.matrix(f) - hull, s))
        return LoopPolytope(box, self.theta_names, tuple((float(a), float(b)) for a, b in zip(lo, hi)),
                            tuple(thetas), tuple(verts), residual, s, True, self.denominator_text)
