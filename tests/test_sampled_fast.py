"""The sampled-data loop's fast paths held to the computations they replaced (oracles written here), on the worksheet's
loop at the sweep's rates: the frequency response from one Hessenberg form against a dense complex solve per frequency,
the margins on it against the same margins on the dense solve, the unsaturated outputs from the output rows' powers
against the stacked powers of the state, and the nonlinear car's corrector against the whole propagator product."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import maglev_opt.analysis.robustness as robustness
import maglev_opt.vehicle._sampled_car as sampled_car_module
from maglev_opt.analysis.responses import worksheet_scenarios
from maglev_opt.analysis.robustness import discrete_frequency_response, discrete_margins, margins
from maglev_opt.analysis.sampled import LINEAR_BLOCK, linear_sampled_outputs, ramp_step_matrix, scenario_samples
from maglev_opt.design.digital import tustin_law
from maglev_opt.jobs.analytic import analytic_study
from maglev_opt.model.loop_model import loop_model
from maglev_opt.model.magnet import CONTACT
from maglev_opt.model.sampled import sampled_loop
from maglev_opt.model.uncertainty import UncertaintyBox, model_set
from problems import worksheet

RATES = (1000.0, 4000.0, 16000.0)  # the sweep's lowest (lightly damped, Ms ~ 50), the export's, and a large loop (43 states)


@pytest.fixture(scope="module")
def loops():
    """(problem, [(rate, loop, law)]) on the first two models of the set whose sampled loop is stable, at each of RATES
    (at 1 kHz the analytic design is stable on the heavy corners only)."""
    problem = worksheet()
    model = loop_model(problem)
    gains = analytic_study(problem).design.gains.vector
    wc = margins(model.loop_gain(gains)).crossover_frequency
    box = UncertaintyBox.from_uncertainty(problem.section("uncertainty"), coil_lag=model.structure.coil_lag)
    out = []
    for fs in RATES:
        stable = []
        for fm, fk, fi in model_set(box):
            p = model.plant
            plant = dataclasses.replace(p, mass=p.mass * fm, stiffness=p.stiffness * fk, current_gain=p.current_gain * fi)
            loop = sampled_loop(model, fs, 1, plant=plant)
            law = tustin_law(gains, loop.period, wc, problem.limits.coil_ampere_turns)
            if loop.closed_loop(law).spectral_radius < 1 and len(stable) < 2:
                stable.append((fs, loop, law))
        assert stable, fs
        out += stable
    return problem, out


def _dense_response(system, z: np.ndarray) -> np.ndarray:
    """The replaced computation: C (z I - A)^-1 B + D by one dense complex LU per point."""
    n = system.A.shape[0]
    lhs = z[:, None, None] * np.eye(n)[None] - system.A[None]
    rhs = np.broadcast_to(system.B.astype(complex), (len(z),) + system.B.shape)
    return (system.C @ np.linalg.solve(lhs, rhs))[:, 0, 0] + system.D[0, 0]


class _DenseResponse:
    """The dense solve in the place of robustness._HessenbergResponse (same call)."""

    def __init__(self, system):
        self.system = system

    def __call__(self, z):
        return _dense_response(self.system, np.atleast_1d(np.asarray(z, dtype=complex)))


def test_hessenberg_response_equals_the_dense_solve(loops):
    _, cases = loops
    for fs, loop, law in cases:
        L = loop.loop_gain(law)
        omega = np.logspace(-2, math.log10(math.pi * fs), 4000)
        fast, dense = discrete_frequency_response(L, omega), _dense_response(L, np.exp(1j * omega * L.dt))
        # both backward stable: they differ by the conditioning of the point (|L| ~ 4e4 at 0.01 rad/s)
        np.testing.assert_allclose(fast, dense, rtol=1e-11, err_msg=f"{fs} Hz")
        # the few-point path (a root finder's) is the grid's elimination in LAPACK: the same values
        few = np.concatenate([discrete_frequency_response(L, omega[k:k + 1]) for k in range(0, 4000, 97)])
        np.testing.assert_allclose(few, fast[::97], rtol=1e-13, err_msg=f"{fs} Hz")


def test_hessenberg_response_is_exact_to_rounding(loops):
    """Against C (zI - A)^-1 B in 200-bit ball arithmetic: the balanced Hessenberg form loses no more than the dense
    solve (unbalanced, it lost 4e-7 of |L| at 16 kHz where the loop's states span metres to ampere-turns)."""
    flint = pytest.importorskip("flint")
    _, cases = loops
    flint.ctx.prec = 200
    for fs, loop, law in cases[-1:]:  # the largest loop
        L = loop.loop_gain(law)
        n = L.A.shape[0]
        for w in (0.5, 20.0, 1000.0, 0.95 * math.pi * fs):
            z = flint.acb(0, flint.arb(w) * flint.arb(L.dt)).exp()
            M = flint.acb_mat([[(z if i == j else 0) - flint.acb(float(L.A[i, j])) for j in range(n)] for i in range(n)])
            x = M.solve(flint.acb_mat([[flint.acb(float(v))] for v in L.B[:, 0]]))
            exact = sum(flint.acb(float(L.C[0, i])) * x[i, 0] for i in range(n))
            exact = complex(float(exact.real.mid()), float(exact.imag.mid()))
            fast = discrete_frequency_response(L, np.array([w, w * (1 + 1e-9)] * 5))[0]  # the grid path (> FEW points)
            dense = _dense_response(L, np.array([np.exp(1j * w * L.dt)]))[0]
            assert abs(fast - exact) <= max(4 * abs(dense - exact), 1e-14 * abs(exact)), (fs, w)


def test_margins_on_the_hessenberg_form_equal_the_margins_on_the_dense_solve(loops, monkeypatch):
    _, cases = loops
    for fs, loop, law in cases:
        L = loop.loop_gain(law)
        fast = discrete_margins(L).to_dict()
        with monkeypatch.context() as m:
            m.setattr(robustness, "_HessenbergResponse", _DenseResponse)
            dense = discrete_margins(L).to_dict()
        for key in ("Ms", "gain_margin_lower", "gain_margin_upper", "phase_margin", "delay_margin", "crossover_frequency"):
            assert fast[key] == pytest.approx(dense[key], rel=1e-11), (fs, key)
        for key in ("gain_crossovers", "phase_crossovers"):
            np.testing.assert_allclose(fast[key], dense[key], rtol=1e-11, err_msg=f"{fs} Hz {key}")
        # where |S| peaks is a flat maximum: found to about sqrt(eps) by either
        assert fast["Ms_frequency"] == pytest.approx(dense["Ms_frequency"], rel=1e-6), fs


def _stacked_powers_outputs(loop, law, scenario, horizon=None) -> np.ndarray:
    """The replaced computation: every state of a block as E^j x_k, j = 1..LINEAR_BLOCK, then the outputs."""
    t, w, slopes = scenario_samples(scenario, loop.period, horizon)
    cl = loop.closed_loop(law)
    N, m = cl.A.shape[0], 2
    E = ramp_step_matrix(loop, law)  # the one-period matrix both share: what is compared is how it is propagated
    resets = sorted({int(k) + 1 for k in np.nonzero(np.any(slopes[1:] != slopes[:-1], axis=1))[0] if 1 <= k + 1 < len(slopes)})
    states = np.empty((len(t), N + 2 * m))
    states[0] = np.concatenate([np.zeros(N), w[0], slopes[0]])
    powers = np.empty((LINEAR_BLOCK, *E.shape))
    powers[0] = E
    for j in range(1, LINEAR_BLOCK):
        powers[j] = E @ powers[j - 1]
    k, next_reset = 1, 0
    while k < len(t):
        while next_reset < len(resets) and resets[next_reset] < k:
            next_reset += 1
        stop = min(len(t) - 1, k + LINEAR_BLOCK - 1, resets[next_reset] if next_reset < len(resets) else len(t))
        states[k:stop + 1] = powers[:stop - k + 1] @ states[k - 1]
        if next_reset < len(resets) and stop == resets[next_reset]:
            states[stop, N:] = np.concatenate([w[stop], slopes[stop]])
        k = stop + 1
    return states[:, :N] @ cl.C.T + states[:, N:N + m] @ cl.D.T


def test_outputs_from_the_output_rows_powers_equal_the_stacked_powers(loops):
    problem, cases = loops
    scenarios = worksheet_scenarios(problem)
    for fs, loop, law in cases:
        for name, sc in scenarios.items():
            for s in (sc, *sc.variants):
                horizon = None if fs < 16000 else 2.0  # the 10 s scenarios' breakpoints all come before 2 s
                fast, old = linear_sampled_outputs(loop, law, s, horizon), _stacked_powers_outputs(loop, law, s, horizon)
                assert fast.shape == old.shape
                peak = np.max(np.abs(old), axis=0)
                # rounding only: 5e-12 of the peak over 10 s of the lightly damped loops (measured 4.5e-12)
                assert np.all(np.max(np.abs(fast - old), axis=0) <= 1e-11 * peak), (fs, name)
                # what the checks read: the peaks, and the sc command's largest increment
                np.testing.assert_allclose(np.max(np.abs(fast), axis=0), peak, rtol=1e-12, err_msg=f"{fs} Hz {name}")
                np.testing.assert_allclose(np.max(np.abs(np.diff(fast[:, 2]))), np.max(np.abs(np.diff(old[:, 2]))), rtol=1e-12)


def _whole_product_piece(sc, magnets, x, u, w0, s, length, substeps):
    """The replaced corrector: the whole propagator applied to the stacked vector again at every corrector pass."""
    h = length / substeps
    E = sc.propagator(h)
    zero_f = np.zeros(sc.car.n_modules)
    for j in range(substeps):
        wj = w0 + s * (j * h)
        f0 = magnets.correction(x, u, wj)
        base = np.concatenate([x, u, wj, f0])
        x1 = E @ np.concatenate([base, s, zero_f])
        for _ in range(2):
            f1 = magnets.correction(x1, u, wj + s * h)
            x1 = E @ np.concatenate([base, s, (f1 - f0) / h])
        x = x1
        gap_now = magnets.gaps(x, wj + s * h)
        if np.any(gap_now <= CONTACT * magnets.z0):
            return x, ((j + 1) * h, int(np.argmin(gap_now - CONTACT * magnets.z0)) + 1)
    return x, None


@pytest.mark.slow
def test_nonlinear_car_corrector_equals_the_whole_propagator_product(monkeypatch):
    from test_export_car import _setup

    problem, model, _, law, _, car, scenarios = _setup()
    for name in ("gust", "step_passing"):  # a ramp in the inputs; steps arriving inside the periods
        fast = sampled_car_module.simulate_sampled_car(car, law.step, scenarios[name], controller_states=law.n_channels,
                                                       plant=model.plant, horizon=0.15)
        with monkeypatch.context() as m:
            m.setattr(sampled_car_module, "_magnet_piece", _whole_product_piece)
            old = sampled_car_module.simulate_sampled_car(car, law.step, scenarios[name], controller_states=law.n_channels,
                                                          plant=model.plant, horizon=0.15)
        for key in ("gap_error", "coil", "sc", "coil_command"):
            a, b = getattr(fast, key), getattr(old, key)
            assert np.max(np.abs(a - b)) <= 1e-12 * np.max(np.abs(b)), (name, key)
        np.testing.assert_allclose(fast.peak_gap_error, old.peak_gap_error, rtol=1e-12)
        np.testing.assert_allclose(fast.peak_coil, old.peak_coil, rtol=1e-12)
