"""Random loops within +/-1e-3 (relative) of the stability boundary: never a false certificate."""

import numpy as np
import scipy.linalg as sla
from helpers_certify import random_stable

from maglev_opt.certify import certify_decay_rate, verify_lyapunov_exact


def _boundary_samples(count, seed):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        n = 3 + k % 2
        A0 = random_stable(rng, n, bad_scaling=k % 3 == 0)
        ev = np.linalg.eigvals(A0)
        s0 = float(np.max(ev.real))
        scale = float(np.max(np.abs(ev)))
        # target spectral abscissa in +/-1e-3 * |lambda|max, away from 0 by 1e-6 relative
        u = rng.uniform(1e-3, 1.0) * (1 if rng.random() < 0.5 else -1)
        A = A0 + (u * 1e-3 * scale - s0) * np.eye(n)
        out.append(A)
    # exactly marginal matrices: eigenvalues exactly on the imaginary axis or at 0
    for w in (1.0, 44.0, 4096.0):
        out.append(np.array([[0.0, w, 0.0], [-w, 0.0, 0.0], [3.0, 1.0, -2.0]]))
        out.append(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -w, -1.0]]))
    return out


def _run(count, seed):
    certified_stable = 0
    n_stable = 0
    rejected_residual = [0]
    for A in _boundary_samples(count, seed):
        sa = float(np.max(np.linalg.eigvals(A).real))
        # the exact gate alone decides: no spectral shortcut, cheap Lyapunov candidate
        cert = certify_decay_rate(A, use_lmi=False, spectral_precheck=False)
        if sa >= -1e-12 * np.max(np.abs(A)):
            assert not cert.certified, (A, sa)
            # the most dangerous candidate: a genuine P > 0 for the mirrored stable
            # neighbour A - (2 sa + tiny) I; the residual check must reject it for A itself
            n = A.shape[0]
            shift = 2 * sa + 1e-6 * np.max(np.abs(np.linalg.eigvals(A)))
            Pn = sla.solve_continuous_lyapunov((A - shift * np.eye(n)).T, -np.eye(n))
            Pn = 0.5 * (Pn + Pn.T)
            chk = verify_lyapunov_exact(A, Pn, 0.0)
            assert not chk.passed
            rejected_residual[0] += chk.failing_block == "residual"
        else:
            n_stable += 1
            if cert.certified:
                certified_stable += 1
                assert cert.decay_rate <= -sa
        # the default path agrees on every unstable / marginal sample
        if sa >= 0:
            assert not certify_decay_rate(A, use_lmi=False).certified
    # the test must be able to fail the other way too: stable samples do get certified
    assert n_stable > 0.3 * count
    assert certified_stable >= 0.95 * n_stable
    assert rejected_residual[0] > 0.3 * count


def test_no_false_certificates_fast():
    _run(100, 11)


def test_no_false_certificates_1000():
    # about 2 s on the reference machine, so it is not marked slow
    _run(1000, 12)


def test_lmi_path_near_boundary():
    # a few samples through the full SDP path as well
    for A in _boundary_samples(12, 13)[:12]:
        sa = float(np.max(np.linalg.eigvals(A).real))
        cert = certify_decay_rate(A, spectral_precheck=False)
        if sa >= 0:
            assert not cert.certified
        else:
            assert cert.certified and cert.decay_rate <= -sa
