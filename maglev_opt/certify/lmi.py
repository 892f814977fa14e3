"""LMI stability and H-infinity certificates (cvxpy + Clarabel), each gated by an exact check."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum

import cvxpy as cp
import numpy as np
import scipy.linalg as sla

from ..analysis.hinf import sigma_max_at
from ..linalg import balancing
from ..results import finite
from .exact import (
    ExactCheck,
    verify_bounded_real_exact,
    verify_common_lyapunov_exact,
    verify_lyapunov_exact,
)

__all__ = [
    "CertificateStatus",
    "SolverInfo",
    "DecayCertificate",
    "HinfCertificate",
    "RobustCertificate",
    "BoxCertificate",
    "certify_decay_rate",
    "certify_hinf_bound",
    "certify_robust_decay",
    "largest_certifiable_box",
]

_SOLVER = "CLARABEL"
_OK = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)


class CertificateStatus(StrEnum):
    """Outcome of a certification attempt; only CERTIFIED means an exact proof passed."""

    CERTIFIED = "certified"
    NOT_CERTIFIED = "not_certified"
    SOLVER_FAILED = "solver_failed"
    INVALID_INPUT = "invalid_input"


@dataclass(frozen=True)
class SolverInfo:
    """Which numerical method produced the candidate, and what it cost.

    Attributes
    ----------
    name : str
        ``"CLARABEL"`` when an SDP was solved, ``"scipy-lyapunov"`` when the certified P
        came from the Lyapunov equation without any SDP (``use_lmi=False`` or large n),
        ``"none"`` when nothing was attempted.
    status : str
        Status of the last solve (or ``"solver_error"`` / ``"not_run"``).
    time_s : float
        Total wall time spent in cvxpy solves.
    n_solves : int
        Number of SDP solves.
    """

    name: str = _SOLVER
    status: str = "not_run"
    time_s: float = 0.0
    n_solves: int = 0

    def to_dict(self) -> dict:
        """Return a JSON-friendly dict.

        Returns
        -------
        dict
            ``{name, status, time_s, n_solves}``.
        """
        return {"name": self.name, "status": self.status, "time_s": float(self.time_s),
                "n_solves": int(self.n_solves)}


def _eig_list(eigs, vertex: int | None = None) -> list:
    out = []
    for z in eigs:
        d = {"re": float(np.real(z)), "im": float(np.imag(z))}
        if vertex is not None:
            d["vertex"] = int(vertex)
        out.append(d)
    return out


def _matrix_list(P) -> list | None:
    return None if P is None else [[float(v) for v in row] for row in np.asarray(P)]


def _verification_dict(v: ExactCheck | None) -> dict:
    if v is None:
        return {"method": "exact-rational", "passed": False, "margin": None,
                "tolerated_perturbation": 0.0}
    return v.to_dict()


@dataclass(frozen=True)
class DecayCertificate:
    """Certificate that ``||x(t)|| <= c exp(-decay_rate t)`` for ``x' = A x``.

    Attributes
    ----------
    status : CertificateStatus
        CERTIFIED only if the exact check of ``P`` at ``decay_rate`` passed.
    decay_rate : float or None
        Largest decay rate that passed the exact check (None if nothing passed).
    spectral_abscissa : float
        ``max Re lambda(A)`` in floating point.
    P : numpy.ndarray or None
        Lyapunov matrix in the original coordinates (exactly the matrix verified).
    verification : ExactCheck or None
        The exact check that decided.
    solver : SolverInfo
        SDP effort.
    offending_eigenvalues : tuple of complex
        Eigenvalues with ``Re >= 0`` (empty for a Hurwitz A).
    p_source : str
        ``"lmi"`` (cvxpy P passed), ``"lyapunov"`` (Lyapunov-equation polish passed) or ``"none"``.
    lmi_decay_rate : float or None
        Supremum found by the LMI bisection (solver's word only, not a proof).
    reason : str
        Human-readable explanation.
    """

    status: CertificateStatus
    decay_rate: float | None
    spectral_abscissa: float
    P: np.ndarray | None = field(repr=False)
    verification: ExactCheck | None
    solver: SolverInfo
    offending_eigenvalues: tuple = ()
    p_source: str = "none"
    lmi_decay_rate: float | None = None
    reason: str = ""

    @property
    def certified(self) -> bool:
        """bool: True iff the status is CERTIFIED."""
        return self.status is CertificateStatus.CERTIFIED

    def to_dict(self) -> dict:
        """Return a JSON-friendly dict of plain floats, lists and strings.

        Returns
        -------
        dict
            Keys: certified, status, decay_rate, spectral_abscissa, P, verification,
            solver, offending_eigenvalues, p_source, lmi_decay_rate, reason.
        """
        return {
            "certified": self.certified,
            "status": self.status.value,
            "decay_rate": finite(self.decay_rate),
            "spectral_abscissa": finite(self.spectral_abscissa),
            "P": _matrix_list(self.P),
            "verification": _verification_dict(self.verification),
            "solver": self.solver.to_dict(),
            "offending_eigenvalues": _eig_list(self.offending_eigenvalues),
            "p_source": self.p_source,
            "lmi_decay_rate": finite(self.lmi_decay_rate),
            "reason": self.reason,
        }


@dataclass(frozen=True)
class HinfCertificate:
    """Certificate ``||C (sI - A)^{-1} B + D||_inf < gamma`` via the bounded-real lemma.

    Attributes
    ----------
    status : CertificateStatus
        CERTIFIED only if the exact BRL check at ``gamma`` passed.
    gamma : float or None
        The bound that passed the exact check.
    gamma_lmi : float or None
        The SDP's minimal gamma (solver's word only).
    spectral_abscissa : float
        ``max Re lambda(A)``.
    P : numpy.ndarray or None
        Storage matrix in original coordinates and units (exactly the matrix verified).
    verification : ExactCheck or None
        The exact check that decided.
    solver : SolverInfo
        SDP effort.
    offending_eigenvalues : tuple of complex
        Eigenvalues with ``Re >= 0``.
    scaling : dict
        Power-of-two state, input and output scalings used inside the SDP.
    reason : str
        Human-readable explanation.
    """

    status: CertificateStatus
    gamma: float | None
    gamma_lmi: float | None
    spectral_abscissa: float
    P: np.ndarray | None = field(repr=False)
    verification: ExactCheck | None
    solver: SolverInfo
    offending_eigenvalues: tuple = ()
    scaling: dict = field(default_factory=dict)
    reason: str = ""

    @property
    def certified(self) -> bool:
        """bool: True iff the status is CERTIFIED."""
        return self.status is CertificateStatus.CERTIFIED

    def to_dict(self) -> dict:
        """Return a JSON-friendly dict of plain floats, lists and strings.

        Returns
        -------
        dict
            Keys: certified, status, gamma, gamma_lmi, spectral_abscissa, P, verification,
            solver, offending_eigenvalues, scaling, reason.
        """
        return {
            "certified": self.certified,
            "status": self.status.value,
            "gamma": finite(self.gamma),
            "gamma_lmi": finite(self.gamma_lmi),
            "spectral_abscissa": finite(self.spectral_abscissa),
            "P": _matrix_list(self.P),
            "verification": _verification_dict(self.verification),
            "solver": self.solver.to_dict(),
            "offending_eigenvalues": _eig_list(self.offending_eigenvalues),
            "scaling": {k: (list(map(float, v)) if isinstance(v, (list, tuple, np.ndarray))
                            else float(v)) for k, v in self.scaling.items()},
            "reason": self.reason,
        }


@dataclass(frozen=True)
class RobustCertificate:
    """Common-Lyapunov certificate for every matrix in the convex hull of given vertices.

    Attributes
    ----------
    status : CertificateStatus
        CERTIFIED only if the exact check passed on every vertex.
    decay_rate : float or None
        Common decay rate that passed the exact check.
    spectral_abscissa : float
        Largest ``max Re lambda(A_i)`` over the vertices.
    vertex_spectral_abscissae : tuple of float
        ``max Re lambda(A_i)`` per vertex.
    P : numpy.ndarray or None
        Common Lyapunov matrix in original coordinates.
    verification : ExactCheck or None
        The exact check that decided (``failing_vertex`` set on failure).
    solver : SolverInfo
        SDP effort.
    offending_eigenvalues : tuple of (int, complex)
        ``(vertex, eigenvalue)`` pairs with ``Re >= 0``.
    lmi_decay_rate : float or None
        Supremum found by the LMI bisection (solver's word only).
    reason : str
        Human-readable explanation.
    """

    status: CertificateStatus
    decay_rate: float | None
    spectral_abscissa: float
    vertex_spectral_abscissae: tuple
    P: np.ndarray | None = field(repr=False)
    verification: ExactCheck | None
    solver: SolverInfo
    offending_eigenvalues: tuple = ()
    lmi_decay_rate: float | None = None
    reason: str = ""

    @property
    def certified(self) -> bool:
        """bool: True iff the status is CERTIFIED."""
        return self.status is CertificateStatus.CERTIFIED

    def to_dict(self) -> dict:
        """Return a JSON-friendly dict of plain floats, lists and strings.

        Returns
        -------
        dict
            Keys: certified, status, decay_rate, spectral_abscissa,
            vertex_spectral_abscissae, n_vertices, P, verification, solver,
            offending_eigenvalues (with ``vertex``), lmi_decay_rate, reason.
        """
        offending = []
        for v, z in self.offending_eigenvalues:
            offending.extend(_eig_list([z], vertex=v))
        return {
            "certified": self.certified,
            "status": self.status.value,
            "decay_rate": finite(self.decay_rate),
            "spectral_abscissa": finite(self.spectral_abscissa),
            "vertex_spectral_abscissae": [float(x) for x in self.vertex_spectral_abscissae],
            "n_vertices": len(self.vertex_spectral_abscissae),
            "P": _matrix_list(self.P),
            "verification": _verification_dict(self.verification),
            "solver": self.solver.to_dict(),
            "offending_eigenvalues": offending,
            "lmi_decay_rate": finite(self.lmi_decay_rate),
            "reason": self.reason,
        }


@dataclass(frozen=True)
class BoxCertificate:
    """Largest box size ``s`` whose vertices share an exactly verified Lyapunov matrix.

    Attributes
    ----------
    status : CertificateStatus
        CERTIFIED if some ``s > 0`` passed.
    box_size : float
        Largest ``s`` that passed (0.0 if none).
    s_max : float
        Upper end of the search interval.
    alpha_min : float
        Decay rate required of every vertex.
    certificate : RobustCertificate or None
        The certificate at ``box_size``.
    history : tuple of (float, bool)
        Every tested ``(s, passed)`` in order.
    """

    status: CertificateStatus
    box_size: float
    s_max: float
    alpha_min: float
    certificate: RobustCertificate | None
    history: tuple = ()

    @property
    def certified(self) -> bool:
        """bool: True iff the status is CERTIFIED."""
        return self.status is CertificateStatus.CERTIFIED

    def to_dict(self) -> dict:
        """Return a JSON-friendly dict.

        Returns
        -------
        dict
            Keys: certified, status, box_size, s_max, alpha_min, certificate, history.
        """
        return {
            "certified": self.certified,
            "status": self.status.value,
            "box_size": float(self.box_size),
            "s_max": float(self.s_max),
            "alpha_min": float(self.alpha_min),
            "certificate": None if self.certificate is None else self.certificate.to_dict(),
            "history": [[float(s), bool(ok)] for s, ok in self.history],
        }


# ---------------------------------------------------------------------------
# numerics helpers
# ---------------------------------------------------------------------------


def _as_square(A) -> np.ndarray:
    A = np.atleast_2d(np.asarray(A, dtype=float))
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be square, got shape {A.shape}")
    return A


def _to_balanced(A: np.ndarray, s: np.ndarray) -> np.ndarray:
    return A * (1.0 / s)[:, None] * s[None, :]


def _p_to_original(Pb: np.ndarray, s: np.ndarray, factor: float = 1.0) -> np.ndarray:
    # x = T x_b with T = diag(s): P = T^-T P_b T^-1. Scaling by powers of two is exact, and
    # the float symmetrisation makes the reported matrix exactly symmetric.
    Pb = 0.5 * (Pb + Pb.T)
    return factor * Pb * (1.0 / s)[:, None] * (1.0 / s)[None, :]


def _sym(X):
    return 0.5 * (X + X.T)


class _SolveLog:
    """Accumulates solver effort across the many solves of a bisection."""

    def __init__(self) -> None:
        self.time_s = 0.0
        self.n = 0
        self.status = "not_run"
        self.errors = 0

    def run(self, prob: cp.Problem) -> bool:
        t0 = time.perf_counter()
        self.n += 1
        try:
            with warnings.catch_warnings():
                # "Solution may be inaccurate" is expected near the supremum; the exact
                # check, not the solver status, decides.
                warnings.simplefilter("ignore", UserWarning)
                prob.solve(solver=_SOLVER)
            self.status = str(prob.status)
            ok = prob.status in _OK
        except cp.error.SolverError:
            # Clarabel stops with InsufficientProgress on infeasible LMIs: not certified here.
            self.status = "solver_error"
            self.errors += 1
            ok = False
        self.time_s += time.perf_counter() - t0
        return ok

    def info(self, name: str = _SOLVER) -> SolverInfo:
        return SolverInfo(name if self.n else "none", self.status, self.time_s, self.n)


class _DecayLMI:
    """LMI ``I <= P <= p_max I``, ``A_i^T P + P A_i + 2 alpha P <= 0`` (DPP in alpha).

    ``vertex_parameters``: the vertices are cvxpy Parameters, and :meth:`update` puts new ones of the same count and
    size into the same problems, so that a bisection over box sizes canonicalizes once (measured on the worksheet's
    robust boxes: a third of the stage was cvxpy rebuilding the same problem; the boxes found are the same). Without
    it the vertices are constants of the problem: the decay-rate bisection of one loop keeps them so, where Clarabel's
    answers near the supremum were measured closer to it (the worksheet's module loop: 1e-8 below the spectral
    abscissa against 1e-5 with parameters). Each problem is built when first solved.
    """

    def __init__(self, vertices_b: Sequence[np.ndarray], p_max: float, *, vertex_parameters: bool = False):
        self.n, self.p_max = vertices_b[0].shape[0], p_max
        if vertex_parameters:
            self.vertices = [cp.Parameter((self.n, self.n)) for _ in vertices_b]
            self.update(vertices_b)
        else:
            self.vertices = [np.asarray(Ab, dtype=float) for Ab in vertices_b]
        self._feasibility = self._margin = None

    def update(self, vertices_b: Sequence[np.ndarray]) -> None:
        """New vertices (as many, as large) in the same problems; only with ``vertex_parameters``."""
        for parameter, Ab in zip(self.vertices, vertices_b, strict=True):
            parameter.value = np.asarray(Ab, dtype=float)

    def _build_feasibility(self):
        eye = np.eye(self.n)
        self.P = cp.Variable((self.n, self.n), symmetric=True)
        self.alpha = cp.Parameter()
        cons = [self.P >> eye, self.P << self.p_max * eye]
        for Ab in self.vertices:
            cons.append(_sym(Ab.T @ self.P + self.P @ Ab + 2 * self.alpha * self.P) << 0)
        # Minimising trace(P) rather than a zero objective: Clarabel's feasibility answers
        # near the supremum were unreliable with a zero objective (InsufficientProgress
        # or false "infeasible" 1e-4 below it), but dependable with this bounded one.
        return cp.Problem(cp.Minimize(cp.trace(self.P)), cons)

    def _build_margin(self):
        # Max-margin variant: a deeper interior point for when the feasibility P is too
        # close to the boundary to survive the exact check.
        eye = np.eye(self.n)
        self.Pm = cp.Variable((self.n, self.n), symmetric=True)
        self.t = cp.Variable()
        self.alpha_m = cp.Parameter()
        cons_m = [self.Pm >> eye, self.Pm << self.p_max * eye]
        for Ab in self.vertices:
            cons_m.append(_sym(Ab.T @ self.Pm + self.Pm @ Ab + 2 * self.alpha_m * self.Pm)
                          + self.t * eye << 0)
        return cp.Problem(cp.Maximize(self.t), cons_m)

    def feasible(self, alpha: float, log: _SolveLog) -> np.ndarray | None:
        if self._feasibility is None:
            self._feasibility = self._build_feasibility()
        self.alpha.value = float(alpha)
        if log.run(self._feasibility) and self.P.value is not None:
            return np.array(self.P.value)
        return None

    def max_margin(self, alpha: float, log: _SolveLog) -> np.ndarray | None:
        if self._margin is None:
            self._margin = self._build_margin()
        self.alpha_m.value = float(alpha)
        if log.run(self._margin) and self.Pm.value is not None and self.t.value is not None \
                and float(self.t.value) > 0:
            return np.array(self.Pm.value)
        return None


def _lyapunov_candidate(Ab: np.ndarray, alpha: float) -> np.ndarray | None:
    # (A + alpha I)^T P + P (A + alpha I) = -I: the residual is I up to rounding, so this
    # is a well-centred candidate right up to the spectral abscissa.
    n = Ab.shape[0]
    try:
        with warnings.catch_warnings():
            # scipy warns (and perturbs) when lambda_i + lambda_j ~ 0, i.e. at the boundary;
            # whatever it returns is only a candidate for the exact check.
            warnings.simplefilter("ignore", RuntimeWarning)
            Pb = sla.solve_continuous_lyapunov((Ab + alpha * np.eye(n)).T, -np.eye(n))
    except (np.linalg.LinAlgError, ValueError):
        return None
    if not np.all(np.isfinite(Pb)):
        return None
    return Pb


def _spectrum(A: np.ndarray):
    eig = np.linalg.eigvals(A)
    sigma = float(np.max(eig.real)) if eig.size else -np.inf
    return eig, sigma, tuple(complex(z) for z in eig if z.real >= 0)


# ---------------------------------------------------------------------------
# decay rate of one system
# ---------------------------------------------------------------------------


#: Below the spectral abscissa's decay rate, where :func:`certify_decay_rate` probes the LMI after its first probe fails.
PROBE_DECADES = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2)


def certify_decay_rate(A, *, rtol: float = 1e-8, backoff: float = 2e-7, p_max: float = 1e6,
                       margin: float = 0.0, use_lmi: bool | None = None,
                       lmi_max_states: int = 16, spectral_precheck: bool = True,
                       max_backoffs: int = 8, probe_first: bool = True) -> DecayCertificate:
    """Certify the largest decay rate ``alpha``: P > 0 with ``A^T P + P A + 2 alpha P < 0``.

    The state is balanced by an exact power-of-two similarity ``A_b = T^-1 A T``. With the
    LMI enabled, bisection on ``alpha`` (a cvxpy Parameter, so re-solves reuse the
    canonicalisation) under ``I <= P_b <= p_max I`` finds the LMI supremum, probing just
    below ``-max Re lambda`` first. The candidate is then checked exactly at
    ``alpha_c = alpha_ref (1 - backoff 4^k)``, ``k = 0, 1, ...`` (solved above, checked
    below: the gap is the margin); if the SDP's P fails, the Lyapunov-equation solution of
    ``(A_b + alpha_c I)^T P + P (A_b + alpha_c I) = -I`` is tried. Only a P that passes
    :func:`~maglev_opt.certify.exact.verify_lyapunov_exact` (on the original A, with P in
    original coordinates ``P = T^-T P_b T^-1``) makes the result CERTIFIED.

    Parameters
    ----------
    A : array_like
        (n, n) state matrix.
    rtol : float, optional
        Relative bisection tolerance on alpha.
    backoff : float, optional
        Relative gap between the solved and the checked decay rate.
    p_max : float, optional
        Upper bound on the balanced P (lower bound is I).
    margin : float, optional
        Required residual margin in the exact check (0: strict positivity).
    use_lmi : bool, optional
        Run the SDP bisection. Default: only when ``n <= lmi_max_states`` (dense SDPs cost
        seconds beyond ~20 states); otherwise the Lyapunov candidate alone is checked.
    lmi_max_states : int, optional
        Size limit for the automatic choice of ``use_lmi``.
    spectral_precheck : bool, optional
        Return NOT_CERTIFIED at once when ``max Re lambda >= 0``. With False the exact check
        alone decides (used to test that it rejects unstable systems).
    max_backoffs : int, optional
        Number of geometric back-offs of the checked alpha.
    probe_first : bool, optional
        Try ``alpha = -max Re lambda (1 - backoff/2)`` before bisecting (one solve when the
        LMI is tight). With False, bisection runs on ``[0, -2 max Re lambda]`` and the LMI
        alone locates its supremum.

    Returns
    -------
    DecayCertificate
        Never raises for unstable or marginal A: those give NOT_CERTIFIED.
    """
    A = _as_square(A)
    n = A.shape[0]
    if not np.all(np.isfinite(A)):
        return DecayCertificate(CertificateStatus.INVALID_INPUT, None, float("nan"), None, None,
                                SolverInfo(name="none"), reason="A has non-finite entries")
    eig, sigma, offending = _spectrum(A)
    if spectral_precheck and sigma >= 0:
        return DecayCertificate(CertificateStatus.NOT_CERTIFIED, None, sigma, None, None,
                                SolverInfo(name="none"), offending, reason=(
                                    "spectral abscissa >= 0: not asymptotically stable"))
    if use_lmi is None:
        use_lmi = n <= lmi_max_states
    s = balancing(A)
    Ab = _to_balanced(A, s)
    alpha_sup = -sigma
    log = _SolveLog()
    P_lmi = None
    alpha_lmi = None
    if use_lmi and alpha_sup > 0:
        lmi = _DecayLMI([Ab], p_max)
        top = alpha_sup * (1.0 - 0.5 * backoff)
        P_lmi = lmi.feasible(top, log) if probe_first else None
        if P_lmi is not None:
            alpha_lmi = top
        else:
            # Without the probe the bracket extends past -max Re(lambda), so the LMI alone
            # has to locate the supremum (used to test the LMI against the eigenvalues).
            lo, hi = 0.0, (top if probe_first else 2.0 * alpha_sup)
            if probe_first:
                # The supremum is -max Re(lambda) for one system: probes a decade further below it each bracket it in
                # a few solves, and the bisection runs on that bracket (measured on the worksheet's module loops: 10
                # solves instead of 28, the same supremum to rtol).
                for decade in PROBE_DECADES:
                    trial = alpha_sup * (1.0 - decade)
                    Pm = lmi.feasible(trial, log)
                    if Pm is not None:
                        lo, P_lmi, alpha_lmi = trial, Pm, trial
                        break
                    hi = trial
            # absolute tolerance fixed up front: a relative one never terminates when
            # nothing is feasible and hi shrinks towards lo = 0
            tol_abs = rtol * alpha_sup
            for _ in range(200):
                if hi - lo <= tol_abs:
                    break
                mid = 0.5 * (lo + hi)
                Pm = lmi.feasible(mid, log)
                if Pm is not None:
                    lo, P_lmi, alpha_lmi = mid, Pm, mid
                else:
                    hi = mid
    alpha_ref = alpha_sup if alpha_lmi is None else min(alpha_lmi, alpha_sup)
    last: ExactCheck | None = None
    for k in range(max_backoffs + 1):
        if alpha_ref > 0:
            alpha_c = alpha_ref * (1.0 - backoff * 4.0 ** k)
        else:
            alpha_c = 0.0  # only stability (alpha = 0) can be asked of a non-decaying A
        if alpha_c < 0:
            break
        cands = []
        if P_lmi is not None and alpha_lmi is not None and alpha_c < alpha_lmi:
            cands.append(("lmi", P_lmi))
        Pl = _lyapunov_candidate(Ab, alpha_c)
        if Pl is not None:
            cands.append(("lyapunov", Pl))
        for source, Pb in cands:
            P = _p_to_original(Pb, s)
            chk = verify_lyapunov_exact(A, P, alpha_c, margin)
            last = chk
            if chk.passed:
                # without any SDP solve the candidate came from the Lyapunov equation alone
                info = log.info() if log.n else SolverInfo("scipy-lyapunov", "no SDP solved",
                                                           0.0, 0)
                return DecayCertificate(CertificateStatus.CERTIFIED, alpha_c, sigma, P, chk,
                                        info, offending, source, alpha_lmi,
                                        "exact check passed")
        if alpha_c == 0.0:
            break
    status = CertificateStatus.NOT_CERTIFIED
    reason = "no candidate P passed the exact check"
    if sigma >= 0:
        reason = "spectral abscissa >= 0 and the exact check rejected every candidate"
    elif use_lmi and log.n and log.errors == log.n and last is None:
        status = CertificateStatus.SOLVER_FAILED
        reason = "every SDP solve failed and no fallback candidate was available"
    return DecayCertificate(status, None, sigma, None, last, log.info(), offending, "none",
                            alpha_lmi, reason)


# ---------------------------------------------------------------------------
# common Lyapunov matrix for a polytope
# ---------------------------------------------------------------------------


def _robust_setup(vertices):
    mats = [_as_square(V) for V in vertices]
    if not mats:
        raise ValueError("need at least one vertex")
    n = mats[0].shape[0]
    for V in mats:
        if V.shape != (n, n):
            raise ValueError("all vertices must have the same shape")
    return mats


def _robust_spectra(mats):
    sig, offending = [], []
    for i, V in enumerate(mats):
        e, sg, off = _spectrum(V)
        sig.append(sg)
        offending.extend((i, z) for z in off)
    return tuple(sig), tuple(offending)


def _robust_check(mats, s, Pb, alpha, margin) -> tuple[np.ndarray, ExactCheck]:
    P = _p_to_original(Pb, s)
    return P, verify_common_lyapunov_exact(mats, P, alpha, margin)


def certify_robust_decay(vertices: Sequence, *, alpha_min: float = 0.0, rtol: float = 1e-4,
                         backoff: float = 1e-3, p_max: float = 1e6, margin: float = 0.0,
                         spectral_precheck: bool = True, max_backoffs: int = 6
                         ) -> RobustCertificate:
    """Largest common decay rate of a polytope of state matrices with one Lyapunov matrix.

    Finds P > 0 with ``A_i^T P + P A_i + 2 alpha P < 0`` for every vertex ``A_i``; since
    the inequality is affine in A this covers the whole convex hull (the caller must
    justify that the true parameter set lies in that hull). Bisection on alpha in
    ``[alpha_min, min_i(-max Re lambda(A_i))]`` with a shared power-of-two balancing (of
    ``sum_i |A_i|``); the final P is checked exactly on every vertex at a slightly smaller
    alpha, with a max-margin re-solve and further back-offs if the check fails.

    Parameters
    ----------
    vertices : sequence of array_like
        Vertex matrices, each (n, n).
    alpha_min : float, optional
        Smallest decay rate worth certifying (0: asymptotic stability).
    rtol : float, optional
        Relative bisection tolerance.
    backoff : float, optional
        Relative gap (of ``alpha - alpha_min``) between solved and checked rate.
    p_max : float, optional
        Upper bound on the balanced P (lower bound I).
    margin : float, optional
        Required residual margin in the exact check.
    spectral_precheck : bool, optional
        Return NOT_CERTIFIED at once when a vertex decays slower than ``alpha_min``.
    max_backoffs : int, optional
        Number of back-offs of the checked alpha toward ``alpha_min``.

    Returns
    -------
    RobustCertificate
        Never raises for unstable vertices: those give NOT_CERTIFIED.
    """
    mats = _robust_setup(vertices)
    if not all(np.all(np.isfinite(V)) for V in mats):
        return RobustCertificate(CertificateStatus.INVALID_INPUT, None, float("nan"), (), None,
                                 None, SolverInfo(name="none"), reason="non-finite vertex")
    sig, offending = _robust_spectra(mats)
    sigma = max(sig)
    alpha_sup = -sigma
    if spectral_precheck and alpha_sup <= alpha_min:
        return RobustCertificate(CertificateStatus.NOT_CERTIFIED, None, sigma, sig, None, None,
                                 SolverInfo(name="none"), offending, reason=(
                                     "some vertex decays no faster than alpha_min"))
    s = balancing(sum(np.abs(V) for V in mats))
    mb = [_to_balanced(V, s) for V in mats]
    lmi = _DecayLMI(mb, p_max)
    log = _SolveLog()
    best_alpha, best_P = None, None
    if alpha_sup > alpha_min:
        top = alpha_sup - 0.5 * backoff * (alpha_sup - alpha_min)
        Pt = lmi.feasible(top, log)
        if Pt is not None:
            best_alpha, best_P = top, Pt
        else:
            lo, hi = alpha_min, top
            tol_abs = rtol * max(abs(alpha_sup), abs(alpha_min), alpha_sup - alpha_min)
            for _ in range(200):
                if hi - lo <= tol_abs:
                    break
                mid = 0.5 * (lo + hi)
                Pm = lmi.feasible(mid, log)
                if Pm is not None:
                    lo, best_alpha, best_P = mid, mid, Pm
                else:
                    hi = mid
    last: ExactCheck | None = None
    ref = best_alpha if best_alpha is not None else alpha_min
    for k in range(max_backoffs + 1):
        if best_alpha is not None:
            alpha_c = alpha_min + (ref - alpha_min) * (1.0 - backoff * 4.0 ** k)
            alpha_c = max(alpha_c, alpha_min)
        else:
            alpha_c = alpha_min
        cands = []
        if best_P is not None and alpha_c < ref:
            cands.append(best_P)
        cands.append(None)  # placeholder for the max-margin solve, run only if needed
        for Pb in cands:
            if Pb is None:
                Pb = lmi.max_margin(alpha_c, log)
                if Pb is None:
                    continue
            P, chk = _robust_check(mats, s, Pb, alpha_c, margin)
            last = chk
            if chk.passed:
                return RobustCertificate(CertificateStatus.CERTIFIED, alpha_c, sigma, sig, P,
                                         chk, log.info(), offending, best_alpha,
                                         "exact check passed on every vertex")
        if alpha_c <= alpha_min:
            break
    # A common P need not exist even when every vertex is Hurwitz, and Clarabel often
    # reports such infeasibility as a SolverError, so failures here are NOT_CERTIFIED.
    reason = "no common P passed the exact check"
    if log.n and log.errors == log.n:
        reason += " (every SDP solve ended in a solver error)"
    return RobustCertificate(CertificateStatus.NOT_CERTIFIED, None, sigma, sig, None, last,
                             log.info(), offending, best_alpha, reason)


def largest_certifiable_box(vertices_of_scale: Callable[[float], Sequence[np.ndarray]],
                            s_max: float, *, alpha_min: float = 0.0, rtol: float = 1e-3,
                            max_iter: int = 40, p_max: float = 1e6, margin: float = 0.0
                            ) -> BoxCertificate:
    """Bisection for the largest box size ``s`` in ``(0, s_max]`` with an exact common-P proof.

    For each trial ``s`` the caller's ``vertices_of_scale(s)`` gives the polytope vertices;
    one max-margin SDP at ``alpha = alpha_min`` yields a common P, which must pass the
    exact check on every vertex. The search assumes the polytopes are nested (larger s,
    larger polytope), which the caller must guarantee.

    Parameters
    ----------
    vertices_of_scale : callable
        ``s -> list of (n, n) arrays``.
    s_max : float
        Largest box size of interest (> 0).
    alpha_min : float, optional
        Decay rate required on the whole polytope (0: strict stability).
    rtol : float, optional
        Bisection tolerance relative to ``s_max``.
    max_iter : int, optional
        Cap on bisection steps.
    p_max : float, optional
        Upper bound on the balanced P.
    margin : float, optional
        Required residual margin in the exact check.

    Returns
    -------
    BoxCertificate
        ``box_size`` is the largest tested s that passed (0.0 if none).
    """
    if not s_max > 0:
        raise ValueError("s_max must be positive")
    history = []
    lmis: dict = {}  # one LMI per vertex count and size, its vertices updated per trial (one canonicalization)

    def attempt(sv: float) -> RobustCertificate | None:
        mats = _robust_setup(vertices_of_scale(sv))
        if not all(np.all(np.isfinite(V)) for V in mats):
            return None
        sig, offending = _robust_spectra(mats)
        if -max(sig) <= alpha_min:
            return None
        s = balancing(sum(np.abs(V) for V in mats))
        balanced = [_to_balanced(V, s) for V in mats]
        key = (len(balanced), balanced[0].shape[0])
        if key in lmis:
            lmi = lmis[key]
            lmi.update(balanced)
        else:
            lmi = lmis[key] = _DecayLMI(balanced, p_max, vertex_parameters=True)
        log = _SolveLog()
        Pb = lmi.max_margin(alpha_min, log)
        if Pb is None:
            return None
        P, chk = _robust_check(mats, s, Pb, alpha_min, margin)
        if not chk.passed:
            return None
        return RobustCertificate(CertificateStatus.CERTIFIED, alpha_min, max(sig), sig, P, chk,
                                 log.info(), offending, None, "exact check passed on every vertex")

    cert = attempt(s_max)
    history.append((s_max, cert is not None))
    if cert is not None:
        return BoxCertificate(CertificateStatus.CERTIFIED, s_max, s_max, alpha_min, cert,
                              tuple(history))
    lo, hi, best = 0.0, s_max, None
    for _ in range(max_iter):
        if hi - lo <= rtol * s_max:
            break
        mid = 0.5 * (lo + hi)
        c = attempt(mid)
        history.append((mid, c is not None))
        if c is not None:
            lo, best = mid, c
        else:
            hi = mid
    status = CertificateStatus.CERTIFIED if best is not None else CertificateStatus.NOT_CERTIFIED
    return BoxCertificate(status, lo if best is not None else 0.0, s_max, alpha_min, best,
                          tuple(history))


# ---------------------------------------------------------------------------
# bounded-real lemma
# ---------------------------------------------------------------------------


def certify_hinf_bound(A, B, C, D=None, *, rel_backoff: float = 1e-5, p_max: float = 1e6,
                       margin: float = 0.0, max_backoffs: int = 6,
                       spectral_precheck: bool = True) -> HinfCertificate:
    """Certify ``||C (sI - A)^{-1} B + D||_inf < gamma`` with the bounded-real lemma.

    Scaling (all powers of two, hence exact): the state by matrix balancing of A, and the
    input and output by scalars ``beta``, ``c`` chosen so the scaled plant
    ``G_s = G / (beta c)`` has a norm near 1 (from a few sampled singular values) and
    ``||B_s|| ~ ||C_s||``. Without that the SDP's gamma comes out about 10x loose. Step 1
    minimises gamma_s; step 2 fixes ``gamma_s = gamma_opt (1 + rel_backoff 3^k)`` and
    maximises the LMI margin for a well-interior P. The storage matrix and bound are mapped
    back (``P = (c / beta) T^-T P_s T^-1``, ``gamma = beta c gamma_s``), and only a pair that
    passes :func:`~maglev_opt.certify.exact.verify_bounded_real_exact` on the original
    (A, B, C, D) is returned as CERTIFIED.

    Parameters
    ----------
    A, B, C, D : array_like
        State-space matrices, shapes (n, n), (n, m), (p, n), (p, m); D defaults to zero.
    rel_backoff : float, optional
        First relative back-off of gamma above the SDP optimum.
    p_max : float, optional
        Upper bound on the scaled storage matrix.
    margin : float, optional
        Required margin in the exact check.
    max_backoffs : int, optional
        Number of geometric (x3) increases of the back-off.
    spectral_precheck : bool, optional
        Return NOT_CERTIFIED at once for a non-Hurwitz A.

    Returns
    -------
    HinfCertificate
        Never raises for unstable A: that gives NOT_CERTIFIED.
    """
    A = _as_square(A)
    n = A.shape[0]
    B = np.asarray(B, dtype=float).reshape(n, -1)
    C = np.asarray(C, dtype=float).reshape(-1, n)
    m, p = B.shape[1], C.shape[0]
    D = np.zeros((p, m)) if D is None else np.asarray(D, dtype=float).reshape(p, m)
    if not all(np.all(np.isfinite(X)) for X in (A, B, C, D)):
        return HinfCertificate(CertificateStatus.INVALID_INPUT, None, None, float("nan"), None,
                               None, SolverInfo(name="none"), reason="non-finite entries")
    eig, sigma, offending = _spectrum(A)
    if spectral_precheck and sigma >= 0:
        return HinfCertificate(CertificateStatus.NOT_CERTIFIED, None, None, sigma, None, None,
                               SolverInfo(name="none"), offending,
                               reason="A is not Hurwitz: the H-inf norm is unbounded")
    s = balancing(A)
    Ab = _to_balanced(A, s)
    Bb = B / s[:, None]
    Cb = C * s[None, :]
    freqs = [0.0, np.inf] + [abs(z) for z in eig] + [abs(z.imag) for z in eig if z.imag]
    g_est = max(sigma_max_at(Ab, Bb, Cb, D, w) for w in freqs) if sigma < 0 else 1.0
    g_est = g_est if g_est > 0 else 1.0
    kb = np.log2(max(np.linalg.norm(Bb, 2), 1e-300))
    kc = np.log2(max(np.linalg.norm(Cb, 2), 1e-300))
    kg = np.log2(g_est)
    beta = float(2.0 ** int(np.round(0.5 * (kg + kb - kc))))
    cout = float(2.0 ** int(np.round(0.5 * (kg - kb + kc))))
    Bs, Cs, Ds = Bb / beta, Cb / cout, D / (beta * cout)
    scaling = {"state": s.tolist(), "input": beta, "output": cout}

    P = cp.Variable((n, n), symmetric=True)
    g = cp.Variable()
    Im, Ip = np.eye(m), np.eye(p)

    def brl(Pv, gv):
        return cp.bmat([[Ab.T @ Pv + Pv @ Ab, Pv @ Bs, Cs.T],
                        [Bs.T @ Pv, -gv * Im, Ds.T],
                        [Cs, Ds, -gv * Ip]])

    log = _SolveLog()
    prob1 = cp.Problem(cp.Minimize(g), [_sym(brl(P, g)) << 0, P >> 0, P << p_max * np.eye(n)])
    g_opt = None
    if log.run(prob1) and g.value is not None:
        g_opt = float(g.value)
    if g_opt is None or not np.isfinite(g_opt) or g_opt <= 0:
        status = CertificateStatus.SOLVER_FAILED if sigma < 0 else CertificateStatus.NOT_CERTIFIED
        return HinfCertificate(status, None, None, sigma, None, None, log.info(), offending,
                               scaling, "bounded-real SDP did not return a bound")
    gamma_lmi = g_opt * beta * cout
    P2 = cp.Variable((n, n), symmetric=True)
    t = cp.Variable()
    gpar = cp.Parameter(nonneg=True)
    N = n + m + p
    prob2 = cp.Problem(cp.Maximize(t), [_sym(brl(P2, gpar)) + t * np.eye(N) << 0, P2 >> 0,
                                        P2 << p_max * np.eye(n)])
    last: ExactCheck | None = None
    for k in range(max_backoffs + 1):
        gs = g_opt * (1.0 + rel_backoff * 3.0 ** k)
        gpar.value = gs
        if not log.run(prob2) or P2.value is None:
            continue
        Porig = _p_to_original(np.array(P2.value), s, cout / beta)
        gamma = gs * beta * cout  # powers of two: exact
        chk = verify_bounded_real_exact(A, B, C, D, Porig, gamma, margin)
        last = chk
        if chk.passed:
            return HinfCertificate(CertificateStatus.CERTIFIED, gamma, gamma_lmi, sigma, Porig,
                                   chk, log.info(), offending, scaling,
                                   "exact bounded-real check passed")
    return HinfCertificate(CertificateStatus.NOT_CERTIFIED, None, gamma_lmi, sigma, None, last,
                           log.info(), offending, scaling,
                           "no backed-off gamma passed the exact check")
