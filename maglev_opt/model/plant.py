"""The open-loop magnet: m x'' = Kz (x - g) + KIc Ic + Fd, its poles and transfer functions (worksheet eq. 7-11)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np
import scipy.signal

from .magnet import OperatingPoint


@cache
def open_loop_function() -> ca.Function:
    """CasADi Function ``open_loop(plant=[m, Kz, KIc])`` -> A, B, C, D.

    States (x, v): magnet displacement toward the rail and its velocity.
    Inputs (Ic, Fd). Outputs (x, v). Written as the force balance and
    differentiated, so the matrices are not typed by hand.
    """
    m, kz, kic = ca.SX.sym("m"), ca.SX.sym("Kz"), ca.SX.sym("KIc")
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 2)
    accel = (kz * x[0] + kic * u[0] + u[1]) / m
    xdot = ca.vertcat(x[1], accel)
    y = x
    plant = ca.vertcat(m, kz, kic)
    mats = [ca.jacobian(xdot, x), ca.jacobian(xdot, u), ca.jacobian(y, x), ca.jacobian(y, u)]
    return ca.Function("open_loop", [plant], mats, ["plant"], ["A", "B", "C", "D"])


@dataclass(frozen=True)
class TransferFunction:
    """A SISO rational function num(s)/den(s), coefficients highest power first."""

    num: np.ndarray
    den: np.ndarray

    def normalized(self, leading: float) -> TransferFunction:
        """Scale so that den's leading coefficient equals ``leading`` (for comparison with printed forms)."""
        k = leading / self.den[0]
        return TransferFunction(self.num * k, self.den * k)


@dataclass(frozen=True)
class OpenLoop:
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    poles: np.ndarray
    transfer_functions: dict  # "x/Ic", "x/Fd", "v/Ic", "v/Fd" -> TransferFunction


def open_loop(op: OperatingPoint) -> OpenLoop:
    """Evaluate the open-loop plant at an operating point: matrices, poles, the four transfer functions."""
    A, B, C, D = (np.array(M, dtype=float) for M in open_loop_function()(op.parameters))
    tfs = {}
    for j, inp in enumerate(("Ic", "Fd")):
        num, den = scipy.signal.ss2tf(A, B, C, D, input=j)
        for i, out in enumerate(("x", "v")):
            n = np.trim_zeros(np.where(np.abs(num[i]) < 1e-12 * np.abs(num[i]).max(initial=1.0), 0.0, num[i]), "f")
            tfs[f"{out}/{inp}"] = TransferFunction(n, den)
    return OpenLoop(A, B, C, D, np.linalg.eigvals(A), tfs)
