import math

import pytest

from maglev_opt import units as U


@pytest.mark.parametrize(
    "text, dim, expected",
    [
        ("17984 lbf/kA_turn", U.CURRENT_GAIN, 79.99681752884),  # numerics notes: about 80.0 N/A
        ("10 Hz", U.ANGULAR_FREQUENCY, 20 * math.pi),  # pint alone would give 10 rad/s
        ("62.8 rad/s", U.ANGULAR_FREQUENCY, 62.8),
        ("1 kHz", U.ANGULAR_FREQUENCY, 2000 * math.pi),
        ("4192.5 slug", U.MASS, 4192.5 * 14.593902937206364),
        ("2 in", U.LENGTH, 0.0508),
        ("50 kA_turn", U.AMPERE_TURNS, 50000.0),
        ("15000 A_turn", U.AMPERE_TURNS, 15000.0),
        ("35 deg", U.ANGLE, math.radians(35)),
    ],
)
def test_to_si(text, dim, expected):
    assert U.to_si(U.parse_quantity(text), dim) == pytest.approx(expected, rel=1e-12)


def test_turn_is_not_ampere_turn():
    # 'turn' is an angle in pint (2*pi rad); the A_turn unit must not pick that up.
    assert U.to_si(U.parse_quantity("1 A_turn"), U.AMPERE_TURNS) == 1.0
    assert not U.AMPERE_TURNS.check(U.parse_quantity("1 A*turn")) or U.to_si(U.parse_quantity("1 A*turn"), U.AMPERE_TURNS) != 1.0


def test_from_si_roundtrip():
    assert U.from_si(0.0254, U.LENGTH, "in") == pytest.approx(1.0)
    assert U.from_si(20 * math.pi, U.ANGULAR_FREQUENCY, "Hz") == pytest.approx(10.0)
