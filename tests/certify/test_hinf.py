"""Hamiltonian H-infinity norm against analytic values and frequency sweeps."""

import numpy as np
import pytest

from maglev_opt.certify import hinf_norm, hinf_norm_grid, hinf_norm_result, sigma_max_at


@pytest.mark.parametrize("a", [1e-3, 0.5, 3.0, 4e3])
def test_first_order(a):
    assert hinf_norm([[-a]], [[1.0]], [[1.0]]) == pytest.approx(1.0 / a, rel=1e-10)


@pytest.mark.parametrize("zeta", [0.001, 0.05, 0.3, 0.6])
@pytest.mark.parametrize("wn", [1.0, 44.43])
def test_second_order_resonance(zeta, wn):
    A = np.array([[0.0, 1.0], [-wn * wn, -2 * zeta * wn]])
    B = np.array([[0.0], [wn * wn]])
    C = np.array([[1.0, 0.0]])
    r = hinf_norm_result(A, B, C)
    exact = 1.0 / (2 * zeta * np.sqrt(1 - zeta * zeta))
    assert r.norm == pytest.approx(exact, rel=1e-9)
    assert r.peak_frequency == pytest.approx(wn * np.sqrt(1 - 2 * zeta * zeta), rel=1e-4)
    assert r.lower <= r.upper <= r.lower * (1 + 1e-9)


def test_feedthrough_cases():
    # (s - 1)/(s + 1) is all-pass: norm 1 at every frequency
    assert hinf_norm([[-1.0]], [[1.0]], [[-2.0]], [[1.0]]) == pytest.approx(1.0, rel=1e-10)
    # 2 + 1/(s + 1): peak 3 at DC
    assert hinf_norm([[-1.0]], [[1.0]], [[1.0]], [[2.0]]) == pytest.approx(3.0, rel=1e-10)
    # D dominates at high frequency: 1 - 0.5/(s + 10) -> sup is |D| = 1 ... at DC 0.95
    assert hinf_norm([[-10.0]], [[1.0]], [[-0.5]], [[1.0]]) == pytest.approx(1.0, rel=1e-10)


def test_unstable_is_infinite():
    assert hinf_norm([[1.0]], [[1.0]], [[1.0]]) == np.inf
    assert not hinf_norm_result([[0.0, 1.0], [-1.0, 0.0]], np.eye(2), np.eye(2)).stable


def test_mimo_against_dense_sweep():
    rng = np.random.default_rng(3)
    for _ in range(5):
        n, m, p = 5, 2, 3
        A = rng.normal(size=(n, n)) - 0.2 * np.eye(n)
        A -= (np.max(np.linalg.eigvals(A).real) + 0.3) * np.eye(n)
        B, C, D = rng.normal(size=(n, m)), rng.normal(size=(p, n)), 0.3 * rng.normal(size=(p, m))
        r = hinf_norm_result(A, B, C, D)
        w = np.concatenate([[0.0], np.logspace(-3, 3, 4000)])
        sweep = hinf_norm_grid(A, B, C, D, w)
        assert sweep <= r.norm * (1 + 1e-10)
        # a fine local sweep around the reported peak reaches the norm
        if np.isfinite(r.peak_frequency) and r.peak_frequency > 0:
            wl = r.peak_frequency * np.linspace(0.999, 1.001, 2001)
            local = max(sigma_max_at(A, B, C, D, x) for x in wl)
            assert local >= r.norm * (1 - 1e-6)
        assert r.norm <= sweep * 1.05  # the dense sweep is not far below either
