"""The closed-form design: formulas, the worksheet's printed digits, and the pole placement it promises."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from maglev_opt.design.analytic import closed_form_design
from maglev_opt.errors import DesignFailure
from maglev_opt.model.closed_loop import LoopStructure, evaluate
from problems import FT, KA_TURN, KIC, KZ, MASS

ZETA = math.sqrt(2) / 2
WCL = 20 * math.pi


def test_gains_against_formulas():
    d = closed_form_design(MASS, KZ, KIC, ZETA, WCL)
    wol = math.sqrt(KZ / MASS)
    r = wol / WCL
    wz = WCL * (1 + math.sqrt(1 + r * (2 * ZETA + r))) / (2 * ZETA + r)
    assert d.gains.Ki == pytest.approx(wol, rel=1e-9)
    assert d.omega_z == pytest.approx(wz, rel=1e-9)
    assert d.gains.Ka == pytest.approx(1 / wz**2, rel=1e-9)
    assert d.gains.Kv == pytest.approx(2 / wz, rel=1e-9)
    assert d.gains.Kf == pytest.approx(MASS * WCL**2 / (KIC * (1 - (WCL / wz) ** 2)), rel=1e-9)


def test_gains_against_worksheet_digits():
    d = closed_form_design(MASS, KZ, KIC, ZETA, WCL)
    kf_ws = d.gains.Kf * FT / KA_TURN  # kA-turn per ft
    assert round(d.gains.Ki, 4) == pytest.approx(28.3601, abs=1e-9)  # worksheet prints 28.3599 (rounded inputs)
    assert d.gains.Ki == pytest.approx(28.360066661, abs=1e-8)
    assert d.omega_z == pytest.approx(79.390258, abs=1e-6)
    assert round(d.gains.Ka, 8) == pytest.approx(0.00015866, abs=1e-12)
    assert round(d.gains.Kv, 4) == pytest.approx(0.0252, abs=1e-12)
    assert round(kf_ws, 1) == pytest.approx(2463.2, abs=1e-9)
    assert kf_ws == pytest.approx(2463.17534, abs=1e-5)


def test_closed_loop_poles():
    d = closed_form_design(MASS, KZ, KIC, ZETA, WCL)
    poles = np.sort_complex(evaluate(LoopStructure.physics(), d.gains.vector, [MASS, KZ, KIC]).poles)
    expected = np.sort_complex(np.array([-44.4288 + 44.4288j, -44.4288 - 44.4288j, -28.3601]))
    assert np.allclose(poles, expected, atol=1e-4)


@settings(max_examples=150, deadline=None)
@given(
    mass=st.floats(100.0, 1e6),
    omega_ol=st.floats(1.0, 200.0),
    kic=st.floats(1.0, 1e4),
    damping=st.floats(0.2, 1.2),
    ratio=st.floats(1.5, 30.0),
    worksheet_mode=st.booleans(),
)
def test_characteristic_polynomial_property(mass, omega_ol, kic, damping, ratio, worksheet_mode):
    """det(sI - A) = (s + wOL)(s^2 + 2 zeta w s + w^2) for random plants and specs, in both modes."""
    kz = mass * omega_ol**2
    w = ratio * omega_ol
    r = omega_ol / w
    zero_over_bandwidth = (1 + math.sqrt(1 + r * (2 * damping + r))) / (2 * damping + r)
    assume(abs(zero_over_bandwidth - 1.0) > 1e-3)  # at wz = wCL, Kf is infinite: too ill-conditioned to compare
    if zero_over_bandwidth < 1.0:
        # wz <= wCL: the spec admits no positive Kf, and the design must say so rather than return gains.
        with pytest.raises(DesignFailure):
            closed_form_design(mass, kz, kic, damping, w)
        return
    d = closed_form_design(mass, kz, kic, damping, w)
    structure = LoopStructure.worksheet() if worksheet_mode else LoopStructure.physics()
    A = evaluate(structure, d.gains.vector, [mass, kz, kic]).A
    got = np.poly(A)
    want = np.polymul([1, omega_ol], [1, 2 * damping * w, w**2])
    assert np.allclose(got, want, rtol=1e-8, atol=0), (got, want)


def test_infeasible_spec_is_a_design_failure():
    # Very high damping at low bandwidth puts the double zero below the bandwidth: no positive Kf.
    with pytest.raises(DesignFailure, match="no closed-form design"):
        closed_form_design(MASS, KZ, KIC, 5.0, 5.0)
