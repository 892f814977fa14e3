"""Typed results: Limit decides satisfaction in one place; units ride in field metadata; JSON is NaN-free."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from maglev_opt.design.analytic import Gains
from maglev_opt.display import Display, limit_value
from maglev_opt.problem import DisplayUnits
from maglev_opt.results import Limit, finite, units_of
from maglev_opt.results import LimitKey as K


def test_limit_on_its_bound_is_satisfied_and_active_beyond_it_is_not():
    assert Limit.check(K("gap_error", "gust"), 1.0, 1.0, "upper", "m").satisfied
    assert not Limit.check(K("gap_error", "gust"), math.nextafter(1.0, 2.0), 1.0, "upper", "m").satisfied
    assert Limit.check(K("phase_margin"), 0.5, 0.5, "lower", "rad").satisfied
    assert not Limit.check(K("phase_margin"), math.nextafter(0.5, 0.0), 0.5, "lower", "rad").satisfied
    on = Limit.check(K("gap_error", "gust"), 1.0, 1.0, "upper", "m")
    assert on.active and on.margin_to_bound == 0.0


def test_strict_limit_and_nan_value_are_not_satisfied():
    assert not Limit.check(K("stability"), 0.0, 0.0, "upper", "1/s", strict=True).satisfied
    assert Limit.check(K("stability"), -1e-12, 0.0, "upper", "1/s", strict=True).satisfied
    assert not Limit.check(K("Ms"), math.nan, 2.0, "upper", "1").satisfied
    assert not Limit.check(K("Ms"), math.nan, 2.0, "lower", "1").satisfied


def test_tolerance_widens_the_edge_by_the_relative_amount_and_margin_is_relative():
    c = Limit.check(K("coil_current", "step"), 15100.0, 15000.0, "upper", "A", tolerance=0.01)
    assert c.satisfied and c.margin_to_bound == pytest.approx(-100.0 / 15000.0, rel=1e-15)
    assert not Limit.check(K("coil_current", "step"), 15151.0, 15000.0, "upper", "A", tolerance=0.01).satisfied
    low = Limit.check(K("delay_margin"), 0.9e-3, 1e-3, "lower", "s")
    assert not low.satisfied and low.margin_to_bound == pytest.approx(-0.1, rel=1e-12)
    with pytest.raises(ValueError):
        Limit.check(K("Ms"), 1.0, 1.0, "below", "1")


def test_units_come_from_field_metadata():
    assert units_of(Gains) == {"Ka": "s^2", "Kv": "s", "Ki": "1/s", "Kf": "A/m"}
    assert Gains.UNITS["omega_z"] == "rad/s"
    assert units_of(Limit) == {"time": "s", "margin_to_bound": "1", "value_tolerance": "1", "plateau_from": "s"}


def test_finite_turns_every_nonfinite_number_into_null():
    tree = {"a": math.inf, "b": [np.float64(math.nan), np.int64(3), 1.5], "c": (np.float32(2.0),)}
    out = finite(tree)
    assert out == {"a": None, "b": [None, 3, 1.5], "c": [2.0]}
    json.loads(json.dumps(out, allow_nan=False))


def test_limit_value_is_rendered_from_the_unit_not_the_name():
    show = Display(DisplayUnits(length="in", ampere_turns="kA_turn"))
    # The same name in two units gives two renderings: the unit decides.
    assert limit_value(0.0254, "m", show) == "1 in"
    assert limit_value(15000.0, "A", show) == "15 kA_turn"
    assert limit_value(math.radians(35.0), "rad", show) == "35 deg"
    assert limit_value(2e-3, "s", show) == "2 ms"
    assert limit_value(2.5, "1", show) == "2.5"
    assert limit_value(None, "m", show) == "n/a"


def test_violation_messages_tell_value_and_bound_apart():
    """A one-line failure message shows a violation however small: enough digits that value and bound differ."""
    from maglev_opt.display import told_apart as _told_apart

    assert _told_apart(0.00127008363450596, 0.00127) == ("0.0012701", "0.00127")
    assert _told_apart(2.428100835549078, 2.0) == ("2.428", "2")
    assert _told_apart(2.0, 2.0) == ("2", "2")
    assert _told_apart(1.0000000000000002, 1.0) == ("1.0000000000000002", "1")


def test_a_value_known_to_a_tolerance_meets_its_bound_only_with_that_to_spare():
    """Issue #20: a peak known to 1e-4 (relative) satisfies an upper bound only when value (1 + 1e-4) <= bound."""
    inside = Limit.check(K("gap_error", "gust"), 0.99995, 1.0, "upper", "m", value_tolerance=1e-4)
    assert not inside.satisfied and inside.margin_to_bound > 0  # inside the bound by less than it is known to
    assert Limit.check(K("gap_error", "gust"), 0.9999, 1.0, "upper", "m", value_tolerance=1e-4).satisfied
    assert Limit.check(K("gap_error", "gust"), 0.99995, 1.0, "upper", "m").satisfied  # an exact value: the bound alone
    assert not Limit.check(K("delay_margin"), 1.00005, 1.0, "lower", "s", value_tolerance=1e-4).satisfied
    assert Limit.check(K("delay_margin"), 1.0002, 1.0, "lower", "s", value_tolerance=1e-4).satisfied
    assert Limit.check(K("gap_error", "gust"), 0.99995, 1.0, "upper", "m", value_tolerance=1e-4).to_dict()["value_tolerance"] == 1e-4


def test_a_limit_is_named_by_its_key_and_the_label_is_derived_never_parsed():
    """The label of every kind of key, and a plain string refused: nothing downstream reads a limit's name for meaning."""
    assert K("gap_error", "gust").label == "peak gap error, gust"
    assert K("coil_current", "step", channel="heave").label == "heave: peak coil current, step"
    assert K("gap_error", "step_passing", module=3).label == "vehicle peak gap error, step_passing, module 3"
    assert K("smallest_gap", "gust", module=2, car="nonlinear").label == "car (nonlinear): smallest air gap, gust, module 2"
    assert K("gain_range", variable="Ki").label == "Ki within tune.gain_range of the closed form"
    key = K("sc_ramp_rate", "combined", channel="f1_roll")
    assert K.from_dict(key.to_dict()) == key and hash(key) == hash(K.from_dict(key.to_dict()))
    assert Limit.check(key, 1.0, 2.0, "upper", "A/s").to_dict()["key"] == {"kind": "sc_ramp_rate", "scenario": "combined",
                                                                           "channel": "f1_roll"}
    with pytest.raises(TypeError):
        Limit.check("peak gap error, gust", 1.0, 1.0, "upper", "m")
    with pytest.raises(ValueError):
        K("gap")


def test_mirror_image_modules_that_tie_to_rounding_name_the_first():
    """A limit names the first of the modules within 1e-9 of the worst (mirror images differ by rounding only), and the
    next one when it is worse by more than that."""
    from maglev_opt.results import first_of_extreme

    assert first_of_extreme([1.0, 3.0, 3.0 * (1 - 1e-13), 2.0]) == 1
    assert first_of_extreme([3.0 * (1 - 1e-13), 3.0, 1.0]) == 0
    assert first_of_extreme([3.0 * (1 - 1e-6), 3.0, 1.0]) == 1
    assert first_of_extreme([1.0, 0.5, 0.5 * (1 + 1e-12)], largest=False) == 1


def test_no_limit_label_holds_the_path_separator():
    """A limit's label is a key of summary.json (the tuning for sampling's nlp_bounds) and part of the report's data
    paths, which "/" separates: a label with "/" in it would be read as n/a there (urban's current rate label once was)."""
    from maglev_opt.results import _KIND_LABELS, LimitKey

    assert not [label for label in _KIND_LABELS.values() if "/" in label]
    assert "/" not in LimitKey("current_rate", "combined").label
