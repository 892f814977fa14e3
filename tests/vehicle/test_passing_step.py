"""The passing step's samples, as matrix products of BLOCK samples at once, against the one-sample-at-a-time recursion
of exact exponentials (the oracle, written here apart): the same samples to rounding, on a stiff car-sized system."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from maglev_opt.model.closed_loop import StateSpace
from maglev_opt.vehicle import passing_step
from maglev_opt.vehicle._passing import BLOCK


def _oracle(system: StateSpace, arrival, heights, t):
    """x_{k+1} = expm([[A, B u_k], [0, 0]] h_k) x_k, one sample at a time; u_k right-continuous at the arrivals."""
    n, columns = system.A.shape[0], [system.input_names.index(f"g{i + 1}") for i in range(len(arrival))]
    z, out = np.append(np.zeros(n), 1.0), []
    for k in range(len(t)):
        u = np.zeros(system.B.shape[1])
        for c, ti, h in zip(columns, arrival, heights):
            u[c] += h if t[k] >= ti else 0.0
        out.append(system.C @ z[:-1] + system.D @ u)
        if k + 1 < len(t):
            M = np.zeros((n + 1, n + 1))
            M[:n, :n], M[:n, n] = system.A, system.B @ u
            z = scipy.linalg.expm(M * (t[k + 1] - t[k])) @ z
    return np.array(out)


def test_the_block_recursion_is_the_exact_one_sample_at_a_time():
    rng = np.random.default_rng(7)
    n, m = 24, 6
    # stiff: poles from -0.5 to -5,000 1/s, as a car's slow body modes and fast coil and Pade poles
    V = rng.standard_normal((n, n))
    A = V @ np.diag(-np.logspace(np.log10(0.5), np.log10(5e3), n)) @ np.linalg.inv(V)
    names = tuple(f"x{i}" for i in range(n)), ("Fz",) + tuple(f"g{i + 1}" for i in range(m)), ("y0", "y1", "y2")
    system = StateSpace(A, rng.standard_normal((n, m + 1)), rng.standard_normal((3, n)), rng.standard_normal((3, m + 1)), *names)
    arrival = np.sort(rng.uniform(0.0, 0.012, m))
    heights = rng.standard_normal(m) * 1e-2
    r = passing_step(system, arrival, heights, 0.02, samples_per_second=20000.0)
    assert len(r.t) > 10 * BLOCK and set(arrival) <= set(r.t)  # many blocks, every arrival a sample
    expected = _oracle(system, arrival, heights, r.t)
    assert np.abs(r.y - expected).max() <= 1e-10 * np.abs(expected).max()
