"""How far the decentralized loop's force-free superconducting currents wander under the rough guideway at speed.

Each module meets the same rail profile r, delayed by tau_i = (X_front - X_i) / V.
The force-free integrator coordinates eta = N^T x (N: the marginal modes, A N = 0)
obey eta' = N^T (A x + B u), so eta(jw) = N^T (A T_k (jw - A_q)^-1 B_q + B) u(jw) / jw
with the quotient (A_q, B_q) Hurwitz. At w = 0 every module sees the same rail
height, a rigid-body shaped input that drives no force-free combination, so the
1/jw is cancelled and the wander has a finite stationary RMS: at speed on one
rail profile the superconducting currents do not drift apart without bound.
(They do under a persistent offset under one module, the ramp that
:func:`~maglev_opt.vehicle.marginal_modes` reports.)

The variance is the integral of |H(jw)|^2 S(w) over the one-sided temporal PSD
S(w) = A V / (w^2 + V^2 Omega_c^2) of the ride model, by the trapezoidal rule on a
log grid. The same integral on a delay-free output is checked against the ride
model's Lyapunov solution (tests).
"""

from __future__ import annotations

import numpy as np

from ..model.closed_loop import StateSpace
from ._structure import ForceFreeSplit


def frequency_rms(response, speed: float, roughness: float, cutoff: float, omega: np.ndarray | None = None) -> np.ndarray:
    """RMS of each output whose response to the rail profile is ``response(omega) -> (n_w, n_out)`` complex.

    One-sided spatial PSD A / (Omega^2 + Omega_c^2) seen at speed V.
    """
    w = np.logspace(-5, 6, 6001) if omega is None else omega
    H = response(w)
    S = roughness * speed / (w**2 + (speed * cutoff) ** 2)
    density = np.abs(H) ** 2 * S[:, None]
    # Trapezoid in w; below the grid's first point the integrand is flat (finite at 0), so add w_0 times it.
    variance = np.trapezoid(density, w, axis=0) + w[0] * density[0]
    return np.sqrt(variance)


def force_free_wander(system: StateSpace, split: ForceFreeSplit, arrival: np.ndarray, factor, speed: float,
                      roughness: float, cutoff: float) -> dict:
    """Stationary RMS of every module's superconducting ampere-turns and of the force-free part alone, at speed (SI).

    Parameters
    ----------
    system
        The full coupled loop (with its force-free integrators; outputs ``sc_1..sc_n``).
    split
        Its force-free split.
    arrival
        tau_i: when module i meets a point of the rail the front module met at 0.
    factor
        The rail's vertical height along each magnet axis (cos of the cant): one number, or one per module.
    """
    factor = np.broadcast_to(np.asarray(factor, dtype=float), (len(arrival),))
    T, keep = split.T, split.kept
    Tk = T[:, keep]
    N = split.internal
    A_q, B_q = Tk.T @ system.A @ Tk, Tk.T @ system.B
    n_in = len(system.input_names)
    g_cols = [system.input_names.index(f"g{i + 1}") for i in range(len(arrival))]
    sc_rows = [system.output_names.index(f"sc_{i + 1}") for i in range(len(arrival))]  # one per module (vehicle._coupled)
    C_sc = system.C[sc_rows]
    eye = np.eye(A_q.shape[0])

    P, Q = N.T @ system.A @ Tk, N.T @ system.B  # eta' = P z + Q u
    C_k, C_N, D_sc = C_sc @ Tk, C_sc @ N, system.D[sc_rows]

    def parts(w):
        total, free = [], []
        for chunk in np.array_split(w, max(1, len(w) // 400)):
            U = np.zeros((len(chunk), n_in), dtype=complex)
            U[:, g_cols] = factor * np.exp(-1j * np.outer(chunk, arrival))
            Z = np.linalg.solve(1j * chunk[:, None, None] * eye[None] - A_q[None], (U @ B_q.T)[:, :, None])[:, :, 0]
            eta = (Z @ P.T + U @ Q.T) / (1j * chunk[:, None])
            F = eta @ C_N.T
            free.append(F)
            total.append(Z @ C_k.T + F + U @ D_sc.T)
        return np.concatenate(total), np.concatenate(free)

    cache: dict = {}

    def response(which):
        def f(w):
            key = w.tobytes()
            if key not in cache:
                cache[key] = parts(w)
            return cache[key][which]
        return f

    # The force-free rate at w = 0 for the rail at one height under every module: zero means a finite RMS.
    u0 = np.zeros(n_in)
    u0[g_cols] = factor
    rate0 = N.T @ (system.A @ (Tk @ np.linalg.solve(-A_q, B_q @ u0)) + system.B @ u0)
    # Against the rate one module's own offset drives (the ramp marginal_modes reports): numerically zero or not.
    u1 = np.zeros(n_in)
    u1[g_cols[0]] = factor[0]
    rate1 = N.T @ (system.A @ (Tk @ np.linalg.solve(-A_q, B_q @ u1)) + system.B @ u1)
    # 2-norms: N is one orthonormal basis of the repeated zero eigenvalue's space, LAPACK's choice; a norm is the same
    # in every such basis, the largest component is not (it moved by 6 % between two BLAS builds).
    rate0, rate1 = float(np.linalg.norm(rate0)), float(np.linalg.norm(rate1))
    bounded = bool(rate0 <= 1e-9 * rate1)
    w = np.logspace(-5, 6, 3001)
    total = frequency_rms(response(0), speed, roughness, cutoff, w)
    free = frequency_rms(response(1), speed, roughness, cutoff, w) if bounded else np.full(len(sc_rows), np.inf)
    return {"rms_sc_ampere_turns": [float(v) for v in total] if bounded else None,
            "rms_force_free_sc_ampere_turns": [float(v) for v in free], "bounded": bounded, "speed": speed,
            "force_free_rate_at_zero_frequency": rate0, "force_free_rate_single_module_offset": rate1,
            "why": ("every module meets the same rail height at low frequency (a rigid-body shaped input), which drives no "
                    "force-free combination: the wander has a finite RMS") if bounded else
                   "the rail at one height drives a force-free combination: the superconducting currents drift without bound"}
