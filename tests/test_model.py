"""Magnet, open-loop plant and the closed loop against the worksheet's printed numbers (sections 1-2)."""

import math

import numpy as np
import pytest

from maglev_opt.model.closed_loop import LoopStructure, evaluate, evaluate_loop_gain, pade_state_space
from maglev_opt.model.magnet import OperatingPoint, magnet_linearization_function, operating_point
from maglev_opt.model.plant import open_loop
from maglev_opt.problem import PlantSpec
from problems import FT, KIC, KZ, MASS, ROUNDED_SI

# Part 1's numbers, taken as plain numbers (the worksheet mixes unit systems here; slip 3).
PART1 = OperatingPoint(mass=50500.0, stiffness=281000.0, current_gain=3372000.0, derivation="given")


def test_part1_poles():
    ol = open_loop(PART1)
    expected = math.sqrt(56762) / 101
    assert sorted(ol.poles.real) == pytest.approx([-expected, expected], rel=1e-12)
    assert expected == pytest.approx(2.35889, abs=5e-6)
    assert ol.A[1, 0] == pytest.approx(562 / 101, rel=1e-12)
    assert ol.B[1, 0] == pytest.approx(6744 / 101, rel=1e-12)
    assert ol.B[1, 1] == pytest.approx(1 / 50500, rel=1e-12)


@pytest.mark.parametrize("name, num, den", [
    ("x/Ic", [6744], [101, 0, -562]),
    ("x/Fd", [1], [50500, 0, -281000]),
    ("v/Ic", [6744, 0], [101, 0, -562]),
    ("v/Fd", [1, 0], [50500, 0, -281000]),
])
def test_part1_transfer_functions(name, num, den):
    tf = open_loop(PART1).transfer_functions[name].normalized(den[0])
    assert tf.den == pytest.approx(den, rel=1e-12, abs=1e-9)
    assert tf.num == pytest.approx(num, rel=1e-12, abs=1e-9)


def test_magnet_jacobians_match_first_principles():
    # Kz = 2 K I^2 / z^3 and KIc = 2 K I / z^2, from CasADi's AD (worksheet.md section 1).
    K, z, i = 3.7e-7, 0.0508, 5.0e4
    kz, kic = (float(v) for v in magnet_linearization_function()(z, i, K))
    assert kz == pytest.approx(2 * K * i**2 / z**3, rel=1e-14)
    assert kic == pytest.approx(2 * K * i / z**2, rel=1e-14)


@pytest.mark.parametrize("given", ["ampere_turns", "magnet_constant"])
def test_first_principles_plant(given):
    m, g, z0, i0 = 4192.5 * 14.593902937206364, 9.80665, 0.0508, 5e4
    force = m * g
    kw = {"nominal_ampere_turns": i0} if given == "ampere_turns" else {"magnet_constant": force * z0**2 / i0**2}
    plant = PlantSpec(mass=m, nominal_gap=z0, gravity=g, **kw)
    op = operating_point(plant)
    assert op.stiffness == pytest.approx(2 * force / z0, rel=1e-12)
    assert op.current_gain == pytest.approx(2 * force / i0, rel=1e-12)
    assert op.omega_ol**2 == pytest.approx(2 * g / z0, rel=1e-12)  # independent of mass
    assert op.ampere_turns == pytest.approx(i0, rel=1e-12)


def test_cant_angle_raises_axial_force():
    m, z0, i0 = 1000.0, 0.05, 4e4
    straight = operating_point(PlantSpec(mass=m, nominal_gap=z0, nominal_ampere_turns=i0))
    canted = operating_point(PlantSpec(mass=m, nominal_gap=z0, nominal_ampere_turns=i0, cant_angle=math.radians(35)))
    assert canted.force == pytest.approx(straight.force / math.cos(math.radians(35)), rel=1e-12)


def test_given_plant_implies_consistent_magnet():
    op = operating_point(PlantSpec(mass=MASS, stiffness=KZ, current_gain=KIC, nominal_gap=2 * 0.0254))
    kz, kic = (float(v) for v in magnet_linearization_function()(op.gap, op.ampere_turns, op.magnet_constant))
    assert kz == pytest.approx(KZ, rel=1e-12) and kic == pytest.approx(KIC, rel=1e-12)


def _sig(a, b, digits):
    return abs(a - b) <= 0.5 * 10 ** (math.floor(math.log10(abs(b))) - digits + 1)


def test_worksheet_state_matrix_nine_digits():
    """Eq. 17-19 with the rounded gains, worksheet mode (states x, v, x3)."""
    A = evaluate(LoopStructure.worksheet(), ROUNDED_SI, [MASS, KZ, KIC]).A
    expected = {
        (1, 0): -3647.333890, (1, 1): -99.48571584, (1, 2): 3947.845867,
        (2, 0): -11.94842305, (2, 1): -0.2670253702, (2, 2): -17.76365515,
    }
    for (i, j), value in expected.items():
        assert _sig(A[i, j], value, 9), (i, j, A[i, j], value)
    assert A[0].tolist() == [0.0, 1.0, 0.0]


def test_worksheet_input_matrix_and_slip1():
    lbf = 4.4482216152605
    per_lbf = lbf / FT  # (m/s^2 per N) -> (ft/s^2 per lbf)
    ws = evaluate(LoopStructure.worksheet(), ROUNDED_SI, [MASS, KZ, KIC])
    phys = evaluate(LoopStructure.physics(), ROUNDED_SI, [MASS, KZ, KIC])
    # Slip 1 kept: Fd/m, printed as 0.0002385211688 and, in the x3 row, -Ki Ka / m = -1.0732454943e-6.
    assert _sig(ws.B[1, 0] * per_lbf, 0.0002385211688, 10)
    assert _sig(ws.B[2, 0] * per_lbf, -1.073245494304810699e-6, 9)
    # Slip 1 corrected: 1/D, worksheet.md's b_Fd = 8.91198e-5.
    Ka, Kv, Ki, Kf = ROUNDED_SI
    D = MASS + Kf * KIC * Ka
    assert phys.B[1, 0] == pytest.approx(1 / D, rel=1e-12)
    assert _sig(phys.B[1, 0] * per_lbf, 8.91198e-5, 6)
    assert _sig(ws.B[1, 1], 3947.845867, 9) and _sig(ws.B[2, 1], 10.59624484369982489, 9)
    # Slip 2: the stiffness on the gap changes only the guideway column.
    assert np.allclose(ws.A, phys.A, rtol=1e-14, atol=0)
    assert phys.B[1, 1] == pytest.approx(ws.B[1, 1] - KZ / D, rel=1e-12)


def test_pade_is_all_pass_and_approximates_delay():
    import casadi as ca

    T = ca.SX.sym("T")
    for order in (1, 2, 3, 4):
        mats = ca.Function("p", [T], list(pade_state_space(T, order)))(1e-3)
        A, B, C, D = (np.array(M, dtype=float) for M in mats)
        for w in (1.0, 100.0, 1000.0, 1e5):
            h = (C @ np.linalg.solve(1j * w * np.eye(order) - A, B) + D)[0, 0]
            assert abs(h) == pytest.approx(1.0, rel=1e-9)
        h = (C @ np.linalg.solve(1j * 100 * np.eye(order) - A, B) + D)[0, 0]
        assert abs(h - np.exp(-1j * 100 * 1e-3)) < 1e-3
        assert np.all(np.linalg.eigvals(A).real < 0)


def test_loop_dynamics_reduce_to_ideal_loop():
    """Fast coil, sensor and delay approach the ideal loop's poles (same equations, one description)."""
    ideal = np.sort_complex(evaluate(LoopStructure.physics(), ROUNDED_SI, [MASS, KZ, KIC]).poles)
    full = evaluate(LoopStructure(coil_lag=True, sensor_filter=True, pade_order=2), ROUNDED_SI, [MASS, KZ, KIC], [1e-7, 1e7, 1e-7])
    slow = full.poles[np.abs(full.poles) < 1e4]
    assert np.allclose(np.sort_complex(slow), ideal, rtol=1e-3)


def test_loop_gain_closes_to_the_closed_loop():
    """Closing L(s) = -G(Ic_inj -> Ic_ctrl) with unit negative feedback gives the closed loop's poles."""
    for structure, loop in [(LoopStructure.physics(), [0, 0, 0]),
                            (LoopStructure(coil_lag=True, sensor_filter=True, pade_order=2), [5e-3, 2000.0, 1e-3])]:
        L = evaluate_loop_gain(structure, ROUNDED_SI, [MASS, KZ, KIC], loop)
        cl = evaluate(structure, ROUNDED_SI, [MASS, KZ, KIC], loop)
        # u = -y_L fed back: x' = A x + B u, y = C x + D u, u = -y  ->  u = -(I + D)^-1 C x
        Acl = L.A - L.B @ np.linalg.solve(np.eye(1) + L.D, L.C)
        assert np.allclose(np.sort_complex(np.linalg.eigvals(Acl)), np.sort_complex(cl.poles), rtol=1e-8)
