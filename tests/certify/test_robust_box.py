"""The uncertainty box as a polytope: the affine law, the containment argument, and the robust certificate it gives."""

import itertools

import casadi as ca
import numpy as np
import pytest

from maglev_opt.certify import certify_robust_decay, verify_common_lyapunov_exact
from maglev_opt.certify.polytope import LoopFamily, UncertaintyBox
from maglev_opt.certify.rounding import ROUNDING_BOUND, balanced_norm, tolerated_perturbation, vertex_balancing
from maglev_opt.design.analytic import closed_form_design
from maglev_opt.jobs.certify import certificate_study
from maglev_opt.model.closed_loop import LoopStructure, closed_loop_function
from maglev_opt.model.loop_model import loop_model
from maglev_opt.problem import load_problem
from maglev_opt.schema.tune import Uncertainty

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]
WORKSHEET_BOX = ["uncertainty.mass_min=0.8", "uncertainty.mass_max=1.1", "uncertainty.stiffness=0.1", "uncertainty.current_gain=0.1"]


def _problem(name, *overrides):
    return load_problem(ROOT / "problems" / f"{name}.toml", list(overrides))


def _family(problem):
    model = loop_model(problem)
    p = model.plant
    gains = closed_form_design(p.mass, p.stiffness, p.current_gain, problem.spec.damping, problem.spec.bandwidth).gains
    return LoopFamily(model, gains.vector), model


STRUCTURES = {
    "worksheet loop (coil lag, sensor, delay)": ("worksheet", ()),
    "ideal loop (algebraic loop, D = m + Kf Ka KIc)": ("closed_form", ()),
    "coil lag without sensor filter, uncertain tau": ("worksheet", ('loop.sensor_bandwidth="0 Hz"',)),
    "delay only (algebraic loop through the Pade feedthrough)": ("worksheet", ('loop.sensor_bandwidth="0 Hz"', 'loop.coil_time_constant="0 s"')),
}
BOX = UncertaintyBox((0.8, 1.1), (0.9, 1.1), (0.9, 1.1), (0.8, 1.2))


@pytest.mark.parametrize("case", list(STRUCTURES))
def test_closed_loop_is_affine_in_theta(case):
    name, overrides = STRUCTURES[case]
    family, _ = _family(_problem(name, *overrides))
    box = BOX  # its coil interval is ignored by loops without a coil lag
    poly = family.polytope(box)
    assert poly.valid
    # the affine map at the theta-box midpoint is the average of the vertex matrices
    mid = np.array([0.5 * (a + b) for a, b in poly.theta_box])
    avg = sum(poly.vertices) / len(poly.vertices)
    scale = max(np.abs(V).max() for V in poly.vertices)
    assert np.abs(family.affine(mid) - avg).max() <= 1e-12 * scale
    # and the one description agrees with the affine map at random points of the box, entry by entry
    for f in box.sample(10, seed=5) + box.corners():
        A = family.matrix(f)
        assert np.abs(A - family.affine(family.theta(f))).max() <= 1e-11 * np.abs(A).max()
    assert poly.residual <= 1e-10


def test_affine_law_is_symbolic_for_the_worksheet_loop():
    # With coil lag and sensor filter A(m = 1, Kz = t0, KIc = t1, tau = 1/t2) has a structurally zero
    # Hessian in t: A is exactly affine in (Kz/m, KIc/m, 1/tau) for m = 1 ...
    st = LoopStructure.physics(2e-3, 2 * np.pi * 500, 1e-3, 2)
    g, t, w, dl = ca.SX.sym("g", 4), ca.SX.sym("t", 3), ca.SX.sym("w"), ca.SX.sym("dl")
    A = closed_loop_function(st)(g, ca.vertcat(1, t[0], t[1]), ca.vertcat(1 / t[2], w, dl))[0]
    H = ca.jacobian(ca.vec(ca.jacobian(ca.vec(A), t)), t)
    assert H.nnz() == 0
    # ... and depends on (m, Kz, KIc) only through (Kz/m, KIc/m)
    family, model = _family(_problem("worksheet"))
    for fm in (0.5, 0.8, 1.3):
        a = family.matrix((fm, 1.0, 1.0, 1.0))
        b = family.matrix((1.0, 1.0 / fm, 1.0 / fm, 1.0))
        assert np.abs(a - b).max() <= 1e-13 * np.abs(a).max()


def test_ideal_loop_depends_on_the_plant_only_through_D():
    family, _ = _family(_problem("closed_form"))
    # scaling m, Kz and KIc together scales D and leaves Kz/D, KIc/D unchanged
    for lam in (0.7, 1.4):
        a = family.matrix((1.0, 1.0, 1.0, 1.0))
        b = family.matrix((lam, lam, lam, 1.0))
        assert np.allclose(family.theta((lam, lam, lam, 1.0)), family.theta((1, 1, 1, 1)), rtol=1e-14)
        assert np.abs(a - b).max() <= 1e-12 * np.abs(a).max()


@pytest.mark.parametrize("case", list(STRUCTURES))
def test_theta_of_every_sampled_point_lies_in_the_theta_box(case):
    name, overrides = STRUCTURES[case]
    family, _ = _family(_problem(name, *overrides))
    poly = family.polytope(BOX)
    lo = np.array([a for a, _ in poly.theta_box])
    hi = np.array([b for _, b in poly.theta_box])
    for f in BOX.sample(200, seed=11):
        th = family.theta(f)
        assert np.all(th >= lo) and np.all(th <= hi)


def test_box_scaling_is_nested_and_keeps_factors_positive():
    box = UncertaintyBox.from_uncertainty(Uncertainty(0.8, 1.1, 0.1, 0.1, 0.2), coil_lag=True)
    assert box.intervals == ((0.8, 1.1), (0.9, 1.1), (0.9, 1.1), (0.8, 1.2))
    assert UncertaintyBox.from_uncertainty(Uncertainty(0.8, 1.1, 0.1, 0.1, 0.2), coil_lag=False).coil_time_constant == (1.0, 1.0)
    assert np.allclose(box.scaled(1.0).intervals, box.intervals, rtol=1e-15)
    for s1, s2 in itertools.combinations([0.0, 0.3, 1.0, 2.0, box.max_scale()], 2):
        for (a1, b1), (a2, b2) in zip(box.scaled(s1).intervals, box.scaled(s2).intervals):
            assert a2 <= a1 <= b1 <= b2
    assert min(lo for lo, _ in box.scaled(box.max_scale()).intervals) > 0
    assert UncertaintyBox().degenerate and not box.degenerate


def test_theta_boxes_of_scaled_boxes_are_nested():
    family, _ = _family(_problem("worksheet"))
    box = UncertaintyBox((0.8, 1.1), (0.9, 1.1), (0.9, 1.1))
    small, large = family.polytope(box.scaled(0.5)), family.polytope(box.scaled(1.5))
    for (a1, b1), (a2, b2) in zip(small.theta_box, large.theta_box):
        assert a2 <= a1 and b1 <= b2


def test_negative_D_gives_no_polytope():
    # order-1 Pade: the feedthrough -1 makes D = m - Kf Ka KIc, negative for these gains
    problem = _problem("worksheet", 'loop.sensor_bandwidth="0 Hz"', 'loop.coil_time_constant="0 s"', "loop.pade_order=1")
    family, _ = _family(problem)
    assert family.denominator((1, 1, 1, 1)) < 0
    poly = family.polytope(BOX)
    assert not poly.valid
    study = certificate_study(problem, family.gains)
    assert not study.robust.certified and "not positive" in study.robust.reason


@pytest.fixture(scope="module")
def worksheet_study():
    problem = _problem("worksheet")
    family, model = _family(problem)
    return certificate_study(problem, family.gains), family


def test_worksheet_design_is_certified_over_its_box(worksheet_study):
    study, family = worksheet_study
    r = study.robust
    assert study.certified and r.certified
    assert r.box.intervals[:3] == ((0.8, 1.1), (0.9, 1.1), (0.9, 1.1))
    # the common P re-verifies exactly on freshly computed vertices
    poly = family.polytope(r.box)
    assert verify_common_lyapunov_exact(list(poly.vertices), r.certificate.P, r.decay_rate).passed
    cov = tolerated_perturbation(poly.vertices, r.certificate.P, r.decay_rate)
    assert cov.covers(ROUNDING_BOUND, poly.residual)
    # no sampled loop of the box decays slower than the certified rate
    worst = max(float(np.max(np.linalg.eigvals(family.matrix(f)).real)) for f in r.box.sample(200, seed=3) + r.box.corners())
    assert worst <= -r.decay_rate
    assert r.decay_rate <= -max(r.certificate.vertex_spectral_abscissae)
    assert 20.0 < r.decay_rate < 27.2


def test_worksheet_largest_box(worksheet_study):
    study, family = worksheet_study
    r = study.robust
    assert r.largest is not None and r.largest.certified
    s = r.largest.box_size
    assert 1.0 <= s <= r.largest.s_max
    assert all(not ok for t, ok in r.largest.history if t > s * (1 + 1e-12))
    poly = family.polytope(r.largest_box)
    assert verify_common_lyapunov_exact(list(poly.vertices), r.largest.certificate.P, 0.0).passed
    worst = max(float(np.max(np.linalg.eigvals(family.matrix(f)).real)) for f in r.largest_box.sample(100, seed=8))
    assert worst < 0


def test_unstable_vertex_is_named():
    # a box so wide in stiffness that its stiff corners lose the loop: the nominal is fine, the box is not
    problem = _problem("closed_form", "uncertainty.stiffness=0.9", "uncertainty.current_gain=0.9")
    study = certificate_study(problem, _family(problem)[0].gains)
    assert study.nominal_certified and not study.robust.certified and not study.certified
    z = study.offending_eigenvalue()
    k, worst = study.robust.worst_vertex()
    assert z["where"] == f"robust vertex {k}" and z["re"] == pytest.approx(worst.real)
    spectra = [float(np.max(np.linalg.eigvals(V).real)) for V in study.robust.polytope.vertices]
    assert z["re"] == pytest.approx(max(spectra))


def test_single_point_box_is_the_nominal_loop():
    problem = _problem("closed_form")
    family, model = _family(problem)
    study = certificate_study(problem, family.gains)
    assert study.robust.box.degenerate and len(study.robust.polytope.vertices) == 1
    assert np.array_equal(study.robust.polytope.vertices[0], study.system.A)
    assert study.robust.largest is None and study.certified
    assert study.to_dict()["robust"]["largest_box"]["status"] == "not_run"


def test_rounding_radius_is_measured_in_balanced_coordinates():
    family, _ = _family(_problem("worksheet"))
    A = family.matrix((1, 1, 1, 1))
    cert = certify_robust_decay([A])
    cov = tolerated_perturbation([A], cert.P, cert.decay_rate)
    s = vertex_balancing([A])
    assert np.all(np.log2(s) == np.round(np.log2(s)))  # powers of two: exact similarity
    assert cov.matrix_scale == pytest.approx(balanced_norm(np.abs(A), s))
    assert cov.relative > ROUNDING_BOUND
    # perturb A entrywise by 10x the assumed rounding: still certified at the same rate
    rng = np.random.default_rng(0)
    Ap = A * (1 + 1e-12 * rng.uniform(-1, 1, A.shape))
    assert verify_common_lyapunov_exact([Ap], cert.P, cert.decay_rate).passed
