"""The certify job: nominal decay rate, H-inf bounds and a robust certificate over the uncertainty box, all verified exactly."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..certify import (
    BoxCertificate,
    CertificateStatus,
    DecayCertificate,
    HinfCertificate,
    HinfNormResult,
    RobustCertificate,
    certify_hinf_bound,
    hinf_norm_result,
)
from ..certify.policy import MEANING, LoopCertificate, certify_loop, robust_certificate, search_largest_box
from ..certify.polytope import THETA_UNITS, LoopFamily, LoopPolytope, UncertaintyBox
from ..certify.rounding import ROUNDING_BOUND, PerturbationBound
from ..design.analytic import Gains
from ..display import Display, table
from ..model.closed_loop import StateSpace
from ..model.loop_model import LoopModel, loop_model
from ..problem import Problem
from ..results import RATE, finite
from ..units import FORCE, LENGTH, from_si
from ..vehicle import Controller
from .analytic import GAIN_UNITS

__all__ = ["CHANNELS", "CertificateStudy", "HinfEntry", "RobustStudy", "certificate_study", "certify_controller"]

#: H-inf channels: name -> (output, input, SI unit of the gain).
CHANNELS = {"gust_to_gap": ("gap_error", "Fd", "m/N"), "guideway_to_coil": ("coil_ampere_turns", "g", "A/m")}
def _eig(z: complex) -> dict:
    return {"re": float(np.real(z)), "im": float(np.imag(z))}


def _rightmost(A: np.ndarray) -> complex:
    """The eigenvalue with the largest real part (of a conjugate pair, the one with Im >= 0)."""
    ev = np.linalg.eigvals(A)
    return complex(max(ev, key=lambda z: (z.real, z.imag)))


def _fmt_eig(z: complex) -> str:
    return f"{z.real:.6g}{z.imag:+.6g}j" if z.imag else f"{z.real:.6g}"


@dataclass(frozen=True)
class HinfEntry:
    """A bounded-real bound on one channel and its exact norm (Hamiltonian bisection)."""

    certificate: HinfCertificate
    exact: HinfNormResult

    @property
    def certified(self) -> bool:
        return self.certificate.certified

    def to_dict(self) -> dict:
        c, e = self.certificate, self.exact
        gap = (c.gamma - e.norm) / e.norm if c.gamma is not None and np.isfinite(e.norm) and e.norm > 0 else None
        return {"bound": finite(c.gamma), "exact": finite(e.norm), "relative_gap": finite(gap),
                "peak_frequency": finite(e.peak_frequency), "certified": c.certified, "status": c.status.value,
                "gamma_lmi": finite(c.gamma_lmi), "verification": c.to_dict()["verification"], "solver": c.solver.to_dict(),
                "reason": c.reason}


@dataclass(frozen=True)
class RobustStudy:
    """The common-Lyapunov certificate over the problem's box and the largest certifiable scaling of it."""

    box: UncertaintyBox
    polytope: LoopPolytope
    certificate: RobustCertificate | None
    coverage: PerturbationBound | None
    largest: BoxCertificate | None
    largest_box: UncertaintyBox | None
    largest_coverage: PerturbationBound | None
    reason: str

    @property
    def certified(self) -> bool:
        return bool(self.certificate is not None and self.certificate.certified and self.coverage is not None
                    and self.coverage.covers(ROUNDING_BOUND, self.polytope.residual))

    @property
    def decay_rate(self) -> float | None:
        return self.certificate.decay_rate if self.certified else None

    def worst_vertex(self) -> tuple[int, complex] | None:
        """The vertex whose rightmost eigenvalue has the largest real part, with that eigenvalue."""
        if not self.polytope.valid:
            return None
        eigs = [_rightmost(V) for V in self.polytope.vertices]
        k = int(np.argmax([z.real for z in eigs]))
        return k, eigs[k]

    def to_dict(self, nominal: dict) -> dict:
        cert = self.certificate.to_dict() if self.certificate is not None else None
        if cert is not None:
            cert.pop("P", None)  # the matrix is in "P" of the top level's robust entry below
        largest = {"status": "not_run", "scale": None, "box": None,
                   "reason": "the box is a single point" if self.box.degenerate else "the stated box itself is not certified"}
        if self.largest is not None:
            covered = self.largest_coverage is not None and self.largest.certified
            largest = {"scale": float(self.largest.box_size) if covered else 0.0,
                       "box": self.largest_box.to_dict(nominal) if self.largest_box is not None and covered else None,
                       "status": self.largest.status.value if covered else CertificateStatus.NOT_CERTIFIED.value,
                       "s_max": float(self.largest.s_max), "alpha_min": float(self.largest.alpha_min),
                       "history": [[float(s), bool(ok)] for s, ok in self.largest.history],
                       "rounding": self.largest_coverage.to_dict() if self.largest_coverage is not None else None}
        return {
            "box": self.box.to_dict(nominal),
            "decay_rate": finite(self.decay_rate),
            "certified": self.certified,
            "status": (CertificateStatus.CERTIFIED if self.certified else CertificateStatus.NOT_CERTIFIED).value,
            "vertices": self.polytope.to_dict()["vertices"],
            "n_vertices": len(self.polytope.vertices),
            "polytope": {k: v for k, v in self.polytope.to_dict().items() if k != "vertices"},
            "largest_box": largest,
            "certificate": cert,
            "P": None if self.certificate is None or self.certificate.P is None else self.certificate.P.tolist(),
            "rounding": self.coverage.to_dict() if self.coverage is not None else None,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class CertificateStudy:
    """Every certificate of one design on a problem's loop.

    Attributes
    ----------
    problem : Problem
        Where the loop came from.
    model : LoopModel
        The one closed-loop description.
    design : str
        ``"analytic"``, ``"tuned"`` or the gains file.
    gains : Gains
        The gains certified (SI).
    system : StateSpace
        Nominal closed loop.
    nominal : DecayCertificate
        Decay-rate certificate of the nominal loop.
    nominal_coverage : PerturbationBound or None
        Its radius against the rounding of A.
    hinf : dict
        Channel name -> :class:`HinfEntry`.
    robust : RobustStudy
        Certificate over the uncertainty box.
    """

    problem: Problem
    model: LoopModel
    design: str
    gains: Gains
    system: StateSpace
    nominal: DecayCertificate
    nominal_coverage: PerturbationBound | None
    hinf: dict
    robust: RobustStudy

    @property
    def nominal_certified(self) -> bool:
        return LoopCertificate(self.nominal, self.nominal_coverage).certified

    @property
    def certified(self) -> bool:
        """bool: nominal decay rate, both H-inf bounds and the robust box all exactly verified."""
        return self.nominal_certified and all(h.certified for h in self.hinf.values()) and self.robust.certified

    @property
    def robust_box(self) -> UncertaintyBox:
        """UncertaintyBox: the box the robust certificate covers."""
        return self.robust.box

    @property
    def failed(self) -> list[str]:
        """Names of the parts that did not verify."""
        out = [] if self.nominal_certified else ["nominal"]
        out += [k for k, h in self.hinf.items() if not h.certified]
        return out + ([] if self.robust.certified else ["robust"])

    def offending_eigenvalue(self) -> dict | None:
        """The eigenvalue with the largest real part of the system that failed (None when certified)."""
        if self.certified:
            return None
        if self.nominal_certified and self.failed == ["robust"] and self.robust.worst_vertex() is not None:
            k, z = self.robust.worst_vertex()
            d = _eig(z)
            d.update({"where": f"robust vertex {k}", "vertex": k,
                      "theta": dict(zip(self.robust.polytope.theta_names, self.robust.polytope.vertex_thetas[k]))})
            return d
        d = _eig(_rightmost(self.system.A))
        d["where"] = "nominal"
        return d

    def _plant_nominal(self) -> dict:
        p = self.model.plant
        return {"mass": p.mass, "stiffness": p.stiffness, "current_gain": p.current_gain,
                "coil_time_constant": self.model.loop_parameters[0] or None}

    def _solver(self) -> dict:
        parts = {"nominal": self.nominal.solver}
        parts.update({k: h.certificate.solver for k, h in self.hinf.items()})
        if self.robust.certificate is not None:
            parts["robust"] = self.robust.certificate.solver
        if self.robust.largest is not None and self.robust.largest.certificate is not None:
            parts["largest_box"] = self.robust.largest.certificate.solver
        ran = [i for i in parts.values() if i.n_solves]
        return {"name": ran[0].name if ran else self.nominal.solver.name,
                "status": self.nominal.solver.status,
                "time_s": float(sum(i.time_s for i in parts.values())),
                "n_solves": int(sum(i.n_solves for i in parts.values())),
                "parts": {k: i.to_dict() for k, i in parts.items()}}

    def _verification(self) -> dict:
        checks = {"nominal": self.nominal.verification}
        checks.update({k: h.certificate.verification for k, h in self.hinf.items()})
        if self.robust.certificate is not None:
            checks["robust"] = self.robust.certificate.verification
        cov = self.nominal_coverage
        return {
            "method": "exact-rational",
            "passed": self.certified,
            "margin": float(cov.check.margin) if cov is not None else None,
            "margin_coordinates": "balanced (exact power-of-two similarity of the nominal loop)",
            "rounding_bound": ROUNDING_BOUND,
            "rounding": {"nominal": cov.to_dict() | {"covered": cov.covers()} if cov is not None else None,
                         "robust": (self.robust.coverage.to_dict()
                                    | {"covered": self.robust.coverage.covers(ROUNDING_BOUND, self.robust.polytope.residual),
                                       "affinity_residual": self.robust.polytope.residual}) if self.robust.coverage is not None else None},
            "checks": {k: (c.to_dict() if c is not None else None) for k, c in checks.items()},
            "time_s": float(sum(c.time_s for c in checks.values() if c is not None)),
            "meaning": MEANING,
        }

    def to_dict(self) -> dict:
        """Every figure in SI (JSON-ready: no NaN or inf, matrices as lists).

        Returns
        -------
        dict
            Keys include certified, status, decay_rate, spectral_abscissa, hinf, robust,
            verification, solver, design, gains, units and, when not certified,
            offending_eigenvalue and failed.
        """
        nominal = self._plant_nominal()
        poles = sorted(self.system.poles, key=lambda z: (z.real, -z.imag))
        out = {
            "status": (CertificateStatus.CERTIFIED if self.certified else CertificateStatus.NOT_CERTIFIED).value,
            "certified": self.certified,
            "problem": self.problem.name,
            "source": self.problem.source,
            "mode": self.problem.mode,
            "design": self.design,
            "gains": self.gains.to_dict(),
            "loop": {"states": list(self.system.state_names)},
            "decay_rate": finite(self.nominal.decay_rate) if self.nominal_certified else None,
            "spectral_abscissa": finite(self.system.spectral_abscissa),
            "closed_loop_poles": [_eig(z) for z in poles],
            "hinf": {k: h.to_dict() for k, h in self.hinf.items()},
            "robust": self.robust.to_dict(nominal),
            "verification": self._verification(),
            "solver": self._solver(),
            "nominal": {k: v for k, v in self.nominal.to_dict().items() if k not in ("verification", "solver")},
            "units": {"decay_rate": RATE, "spectral_abscissa": RATE, "closed_loop_poles": "rad/s", "gains": GAIN_UNITS,
                      "hinf": {k: unit for k, (_, _, unit) in CHANNELS.items()} | {"peak_frequency": "rad/s"},
                      "robust": {"box": "factors on the nominal value; si: kg, N/m, N/A, s",
                                 "theta": dict(zip(self.robust.polytope.theta_names, _theta_units(self.robust))),
                                 "decay_rate": RATE},
                      "solver": {"time_s": "s"}, "verification": {"time_s": "s"}},
        }
        if not self.certified:
            out["offending_eigenvalue"] = self.offending_eigenvalue()
            out["failed"] = self.failed
        return out

    def text(self, display) -> str:
        """Human-readable report in the problem's display units.

        Parameters
        ----------
        display : maglev_opt.problem.DisplayUnits
            The problem's [display] units.

        Returns
        -------
        str
        """
        show = Display(display)
        g = self.gains
        d = self.to_dict()
        verdict = "CERTIFIED" if self.certified else "NOT CERTIFIED (" + ", ".join(self.failed) + ")"
        parts = [f"maglev-opt certify: {self.problem.name} ({self.problem.mode} mode, {self.design} gains): {verdict}",
                 table([("Ka", f"{g.Ka:.8g} s^2"), ("Kv", f"{g.Kv:.8g} s"), ("Ki", f"{g.Ki:.9g} 1/s"),
                        ("Kf", f"{show.kf(g.Kf)}  ({g.Kf:.8g} A/m)")], "Gains")]
        sa = self.system.spectral_abscissa
        rows = [("states", f"{len(self.system.state_names)} ({', '.join(self.system.state_names)})"),
                ("rightmost pole", f"{_fmt_eig(_rightmost(self.system.A))} rad/s (-max Re = {-sa:.8g} 1/s)")]
        if self.nominal_certified:
            rel = (-sa - self.nominal.decay_rate) / -sa
            cov = self.nominal_coverage
            rows += [("decay rate", f"{self.nominal.decay_rate:.8g} 1/s certified ({rel:.2g} below -max Re)"),
                     ("exact check", f"passed; margin {cov.check.margin:.3g} (balanced), covers entrywise error "
                                     f"{cov.relative:.2g} of A (rounding assumed <= {ROUNDING_BOUND:g})")]
        else:
            rows.append(("decay rate", f"not certified: {self.nominal.reason}"
                         + ("" if self.nominal_coverage is None or self.nominal_coverage.covers()
                            else f"; radius covers only {self.nominal_coverage.relative:.2g} < {ROUNDING_BOUND:g} of A")))
        parts.append(table(rows, "Nominal closed loop"))
        rows = []
        for name, label, fmt in (("gust_to_gap", "gust -> gap error", lambda v: _per_force(show, v)),
                                 ("guideway_to_coil", "guideway -> coil", show.kf)):
            h = d["hinf"][name]
            unit = CHANNELS[name][2]
            if h["certified"]:
                rows.append((label, f"<= {fmt(h['bound'])} ({h['bound']:.7g} {unit}); exact {fmt(h['exact'])} "
                                    f"({h['exact']:.7g} {unit}, +{h['relative_gap']:.2g} relative)"))
            else:
                rows.append((label, f"no bound: {h['reason']}"))
        parts.append(table(rows, "H-inf bounds (bounded-real lemma, exact check; exact norm by Hamiltonian bisection)"))
        parts.append(table(self._robust_rows(show), "Robust over the uncertainty box"))
        if not self.certified:
            z = d["offending_eigenvalue"]
            parts.append(f"offending eigenvalue ({z['where']}): {_fmt_eig(complex(z['re'], z['im']))} rad/s")
        parts.append(MEANING)
        return "\n\n".join(parts)

    def _robust_rows(self, show: Display) -> list[tuple[str, str]]:
        r, poly = self.robust, self.robust.polytope
        rows = [("box", _box_text(r.box, self._plant_nominal(), show))]
        if poly.valid:
            spans = ", ".join(poly.varying) or "nothing (a single point)"
            rows.append(("polytope", f"{len(poly.vertices)} vertices spanned by {spans} ({poly.denominator}; A is affine in "
                                     f"{', '.join(poly.theta_names)}); measured distance of true loops from the hull {poly.residual:.2g} (balanced)"))
        if r.certified:
            rows.append(("decay rate", f"{r.decay_rate:.6g} 1/s for every loop in the box (common P, exact check on every vertex, "
                                       f"covers entrywise error {r.coverage.relative:.2g})"))
        else:
            rows.append(("decay rate", f"not certified: {r.reason}"))
        if r.largest is None:
            rows.append(("largest box", "not searched: " + ("the box is a single point; set uncertainty.mass_min, mass_max, "
                                                            "stiffness or current_gain" if r.box.degenerate else
                                                            "the stated box itself is not certified")))
        elif r.largest.certified and r.largest_coverage is not None and r.largest_box is not None:
            rows.append(("largest box", f"{r.largest.box_size:.4g} x this box about its centre (stable, searched up to "
                                        f"{r.largest.s_max:.3g} x): {_box_text(r.largest_box, self._plant_nominal(), show)}"))
        else:
            rows.append(("largest box", f"no scaled box certified (searched up to {r.largest.s_max:.3g} x)"))
        return rows


def _theta_units(robust: RobustStudy) -> tuple:
    return tuple(THETA_UNITS[n] for n in robust.polytope.theta_names)


def _per_force(show: Display, v: float) -> str:
    """A compliance in m/N as display length per display force."""
    u = show.units
    return f"{from_si(v, LENGTH, u.length) / from_si(1.0, FORCE, u.force):.6g} {u.length}/{u.force}"


def _box_text(box: UncertaintyBox, nominal: dict, show: Display) -> str:
    (m0, m1), (k0, k1), (i0, i1), (t0, t1) = box.intervals
    text = (f"mass {show.mass(m0 * nominal['mass'])} .. {show.mass(m1 * nominal['mass'])} ({m0:.4g}..{m1:.4g} x); "
            f"Kz (gap) {show.stiffness(k0 * nominal['stiffness'])} .. {show.stiffness(k1 * nominal['stiffness'])} ({k0:.4g}..{k1:.4g} x); "
            f"KIc {show.current_gain(i0 * nominal['current_gain'])} .. {show.current_gain(i1 * nominal['current_gain'])} ({i0:.4g}..{i1:.4g} x)")
    if nominal.get("coil_time_constant") and t0 != t1:
        tau = nominal["coil_time_constant"]
        text += f"; coil lag {1e3 * t0 * tau:.4g} .. {1e3 * t1 * tau:.4g} ms ({t0:.4g}..{t1:.4g} x)"
    return text


def certificate_study(problem: Problem, gains, *, design: str = "analytic", model: LoopModel | None = None) -> CertificateStudy:
    """Certify one design on a problem's loop: decay rate, H-inf bounds, robust box, each verified exactly.

    Parameters
    ----------
    problem : Problem
        The validated problem (its loop, plant and [uncertainty] box).
    gains : Gains or sequence of float
        ``Gains`` or ``[Ka, Kv, Ki, Kf]`` in SI.
    design : str, optional
        Label of where the gains came from (reported only).
    model : LoopModel, optional
        The loop to certify (default: the problem's); a modal channel's loop at its own plant. The box's
        factors apply to that loop's plant.

    Returns
    -------
    CertificateStudy
        Never raises for unstable gains: those give ``certified = False`` with the
        offending eigenvalue.

    Raises
    ------
    ValueError
        If ``gains`` is not four finite numbers.
    """
    if not isinstance(gains, Gains):
        values = [float(v) for v in gains]
        if len(values) != 4:
            raise ValueError(f"gains must be [Ka, Kv, Ki, Kf], got {len(values)} numbers")
        gains = Gains(*values)
    if not all(np.isfinite(gains.vector)):
        raise ValueError(f"gains must be finite, got {gains.vector}")
    model = model or loop_model(problem)
    system = model.closed_loop(gains.vector)
    loop = certify_loop(system.A)
    nominal, coverage = loop.certificate, loop.coverage
    hinf = {}
    for name, (out, inp, _) in CHANNELS.items():
        ch = system.channel(out, inp)
        hinf[name] = HinfEntry(certify_hinf_bound(ch.A, ch.B, ch.C, ch.D), hinf_norm_result(ch.A, ch.B, ch.C, ch.D))
    robust = _robust_study(model, gains, problem)
    return CertificateStudy(problem, model, design, gains, system, nominal, coverage, hinf, robust)


def _robust_study(model: LoopModel, gains: Gains, problem: Problem) -> RobustStudy:
    family = LoopFamily(model, gains.vector)
    box = UncertaintyBox.from_uncertainty(problem.section("uncertainty"), coil_lag=model.structure.coil_lag)
    poly = family.polytope(box)
    cert, cov, reason = robust_certificate(poly)
    largest = largest_box = largest_cov = None
    # A single-point box has nothing to scale, and a box that failed has no certified scale >= 1
    # to start from: the text says which.
    if not box.degenerate and cert is not None and cert.certified:
        largest, largest_box, largest_cov = search_largest_box(family, box)
    return RobustStudy(box, poly, cert, cov, largest, largest_box, largest_cov, reason)


def certify_controller(problem: Problem, controller: Controller, *, model: LoopModel | None = None):
    """Certify every channel's loop of a controller with gains at its own plant (:func:`certificate_study` each).

    Returns a :class:`~maglev_opt.jobs.run_result.DesignCertificate`: certified when every channel's loop is. The
    coupled car itself (all channels and the rigid body at once) is certified by the vehicle job.
    """
    from .designs import channel_loops
    from .run_result import DesignCertificate

    # In this process, one channel after another: Clarabel's factorization runs on a Rayon thread pool, and a pool a
    # process started before a fork deadlocks its forked children (measured: the Transrapid's certificate stage hung
    # in faer's parallel LDL^T in both workers).
    loops = {label: certificate_study(problem, g, design=label, model=m)
             for label, m, g in channel_loops(controller, model or loop_model(problem))}
    return DesignCertificate(loops, next(iter(loops)) if len(loops) == 1 else None)
