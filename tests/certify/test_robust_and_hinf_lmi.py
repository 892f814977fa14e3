"""Common-P polytope certificates, box search, and bounded-real H-inf bounds."""

import itertools
import json

import numpy as np
import pytest
from helpers_certify import WORKSHEET_A, WORKSHEET_B, WORKSHEET_C, random_stable

from maglev_opt.certify import (
    CertificateStatus,
    certify_hinf_bound,
    certify_robust_decay,
    hinf_norm,
    largest_certifiable_box,
    verify_bounded_real_exact,
    verify_common_lyapunov_exact,
    verify_lyapunov_exact,
)


def _worksheet_polytope(rel):
    # +/- rel on stiffness, damping and current-coupling gains: 8 vertices
    out = []
    for signs in itertools.product((-1.0, 1.0), repeat=3):
        V = WORKSHEET_A.copy()
        for (i, j), sg in zip([(1, 0), (1, 1), (1, 2)], signs):
            V[i, j] *= 1.0 + sg * rel
        out.append(V)
    return out


def test_robust_polytope_around_worksheet_certifies():
    verts = _worksheet_polytope(0.05)
    cert = certify_robust_decay(verts)
    assert cert.certified, cert.reason
    assert 0 < cert.decay_rate <= -max(cert.vertex_spectral_abscissae)
    assert verify_common_lyapunov_exact(verts, cert.P, cert.decay_rate).passed
    # an interior point built in floats lies in the hull up to rounding, which the
    # reported tolerated perturbation covers
    w = np.random.default_rng(0).dirichlet(np.ones(len(verts)))
    Ai = sum(wi * V for wi, V in zip(w, verts))
    assert cert.verification.tolerated_perturbation > 1e-12 * np.abs(Ai).max()
    assert verify_lyapunov_exact(Ai, cert.P, cert.decay_rate).passed
    d = cert.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["certified"] and d["n_vertices"] == 8


def test_robust_with_unstable_vertex_not_certified():
    verts = _worksheet_polytope(0.05)
    bad = WORKSHEET_A.copy()
    bad[1, 0] *= -1.0  # negative stiffness
    verts.append(bad)
    for pre in (True, False):
        cert = certify_robust_decay(verts, spectral_precheck=pre)
        assert cert.status is CertificateStatus.NOT_CERTIFIED
        assert any(v == 8 for v, _ in cert.offending_eigenvalues)
        d = cert.to_dict()
        json.dumps(d, allow_nan=False)
        assert d["offending_eigenvalues"][0]["vertex"] == 8


def test_stable_vertices_without_common_p_not_certified():
    # both vertices are Hurwitz, but their midpoint [[-1, 2], [2, -1]] is not
    A1 = np.array([[-1.0, 4.0], [0.0, -1.0]])
    A2 = np.array([[-1.0, 0.0], [4.0, -1.0]])
    cert = certify_robust_decay([A1, A2])
    assert not cert.certified
    assert cert.spectral_abscissa < 0


def test_largest_box_matches_analytic_limit():
    # hull of [[-1, s], [0, -1]] and [[-1, 0], [s, -1]] is stable iff s < 2 (P = I works)
    def verts(s):
        return [np.array([[-1.0, s], [0.0, -1.0]]), np.array([[-1.0, 0.0], [s, -1.0]])]

    box = largest_certifiable_box(verts, 4.0, rtol=1e-3)
    assert box.certified
    assert 2.0 * (1 - 3e-3) <= box.box_size < 2.0
    assert all(not ok for s, ok in box.history if s >= 2.0)
    assert verify_common_lyapunov_exact(verts(box.box_size), box.certificate.P).passed
    json.dumps(box.to_dict(), allow_nan=False)
    # an unreachable requirement gives nothing
    none = largest_certifiable_box(verts, 4.0, alpha_min=5.0)
    assert not none.certified and none.box_size == 0.0


def _hinf_ok(A, B, C, D):
    cert = certify_hinf_bound(A, B, C, D)
    g = hinf_norm(A, B, C, D)
    assert cert.certified, cert.reason
    assert cert.gamma >= g
    assert cert.gamma <= g * (1 + 1e-4)
    assert verify_bounded_real_exact(A, B, C, D, cert.P, cert.gamma).passed
    json.dumps(cert.to_dict(), allow_nan=False)
    return cert


def test_hinf_bound_worksheet():
    cert = _hinf_ok(WORKSHEET_A, WORKSHEET_B, WORKSHEET_C, np.zeros((1, 1)))
    assert cert.solver.name == "CLARABEL"


@pytest.mark.parametrize("zeta", [0.02, 0.3])
def test_hinf_bound_resonance(zeta):
    wn = 44.43
    A = np.array([[0.0, 1.0], [-wn * wn, -2 * zeta * wn]])
    B = np.array([[0.0], [wn * wn]])
    C = np.array([[1.0, 0.0]])
    cert = _hinf_ok(A, B, C, np.zeros((1, 1)))
    exact = 1.0 / (2 * zeta * np.sqrt(1 - zeta * zeta))
    assert exact <= cert.gamma <= exact * (1 + 1e-4)


@pytest.mark.parametrize("seed", range(3))
def test_hinf_bound_random_mimo(seed):
    rng = np.random.default_rng(300 + seed)
    n, m, p = 4, 2, 2
    A = random_stable(rng, n, bad_scaling=seed == 2)
    B = rng.normal(size=(n, m)) * 10.0 ** rng.uniform(-2, 3)
    C = rng.normal(size=(p, n)) * 10.0 ** rng.uniform(-4, 1)
    D = 0.1 * rng.normal(size=(p, m)) * np.linalg.norm(C @ np.linalg.solve(-A, B), 2)
    _hinf_ok(A, B, C, D)


def test_hinf_unstable_not_certified():
    A = WORKSHEET_A.copy()
    A[1, 0] *= -1.0
    for pre in (True, False):
        cert = certify_hinf_bound(A, WORKSHEET_B, WORKSHEET_C, spectral_precheck=pre)
        assert not cert.certified and cert.gamma is None
        assert cert.offending_eigenvalues
        json.dumps(cert.to_dict(), allow_nan=False)
