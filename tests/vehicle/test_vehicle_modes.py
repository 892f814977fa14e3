"""Slip 6 (the car's pitch and yaw inertia) and the modal decomposition of the coupled vehicle loop."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from maglev_opt.cli.main import main
from maglev_opt.design.analytic import closed_form_design
from maglev_opt.jobs.run import worksheet_slips
from maglev_opt.model.loop_model import loop_model
from maglev_opt.vehicle import (
    DOF_NAMES,
    BodyInertia,
    ModuleLayout,
    body_inertia,
    canted_geometry,
    coupled_vehicle,
    decompose_modes,
    vehicle_body,
)
from problems import FT, SLUG, worksheet, worksheet_faithful

SLUG_FT2 = SLUG * FT**2
CAR = 4192.5 * SLUG


# ---------------------------------------------------------------------- slip 6
def test_physics_inertia_is_the_uniform_car_over_the_module_span():
    problem = worksheet()
    inertia = body_inertia(problem.section("vehicle"), CAR, problem.mode)
    # 4192.5 slug * (2 * 56.7 ft)^2 / 12, by hand: 4,492,809 slug ft^2 (the 4.49e6).
    expected = 4192.5 * 113.4**2 / 12
    assert expected == pytest.approx(4.4928e6, rel=1e-4)
    assert inertia.pitch / SLUG_FT2 == pytest.approx(expected, rel=1e-12)
    assert inertia.yaw / SLUG_FT2 == pytest.approx(expected, rel=1e-12)
    assert "slip 6 corrected" in inertia.derivation


def test_worksheet_mode_keeps_882500_and_its_radius_of_gyration_is_14_5_ft():
    problem = worksheet_faithful()
    inertia = body_inertia(problem.section("vehicle"), CAR, problem.mode)
    assert inertia.pitch / SLUG_FT2 == pytest.approx(882500, rel=1e-12)
    assert inertia.yaw / SLUG_FT2 == pytest.approx(882500, rel=1e-12)
    radius_ft = math.sqrt(inertia.pitch / CAR) / FT
    assert radius_ft == pytest.approx(14.508, abs=1e-3)
    # ... which is a uniform car sqrt(12) * 14.5 = 50.3 ft long, under half the 113.4 ft module span.
    assert math.sqrt(12) * radius_ft == pytest.approx(50.26, abs=0.01)


def test_length_and_explicit_inertia_keys():
    problem = worksheet('vehicle.length="50 ft"', 'vehicle.yaw_inertia="1e6 slug*ft**2"')
    inertia = body_inertia(problem.section("vehicle"), CAR, problem.mode)
    assert inertia.pitch / SLUG_FT2 == pytest.approx(4192.5 * 50**2 / 12, rel=1e-12)
    assert inertia.yaw / SLUG_FT2 == pytest.approx(1e6, rel=1e-12)
    assert "vehicle.yaw_inertia from the problem" in inertia.derivation


def test_slip_6_in_the_slips_table_and_corrected_only_by_default():
    by_slip = {s["slip"]: s for s in worksheet_slips("physics")}
    assert by_slip[6]["corrected"] and "m l^2/12" in by_slip[6]["correction"] and "14.5 ft" in by_slip[6]["worksheet"]
    assert not {s["slip"]: s for s in worksheet_slips("physics", inertia_given=True)}[6]["corrected"]
    assert not {s["slip"]: s for s in worksheet_slips("worksheet")}[6]["corrected"]


def test_inertia_keys_are_listed(capsys):
    assert main(["keys", "--markdown"]) == 0
    out = capsys.readouterr().out
    for k in ("vehicle.pitch_inertia", "vehicle.yaw_inertia", "vehicle.length"):
        assert f"`{k}`" in out


# ---------------------------------------------------------------------- modal decomposition
#: The tuned design of `make run` on problems/worksheet.toml before the vehicle modes entered the tuner (SI).
TUNED = [6.534223824923685e-05, 0.016166909197399094, 567.2013501394695, 4588638.477064946]
WORKSHEET_INERTIA = ('vehicle.pitch_inertia="882500 slug*ft**2"', 'vehicle.yaw_inertia="882500 slug*ft**2"')


def _closed_form(problem):
    p = loop_model(problem).plant
    return closed_form_design(p.mass, p.stiffness, p.current_gain, problem.spec.damping, problem.spec.bandwidth).gains.vector


def _full(model, body, gains):
    return coupled_vehicle(model.structure, gains, list(model.loop_parameters), body.magnets, body.mass_matrix, body.geometry.axis_rows,
                           body.passive_stiffness, body.passive_damping, body.load_rows, DOF_NAMES, ("Fz", "Fy"), passive_rail=body.passive_rail)


def _assert_exact(model, body, gains):
    """Eigenvalues of the full coupled loop = union of the modal loops' (1e-9 relative), and T' A T block diagonal."""
    dec = decompose_modes(body, model.plant.mass, model.plant.stiffness)
    full = _full(model, body, gains)
    loop = list(model.loop_parameters)
    mine = np.linalg.eigvals(full.A)
    theirs = dec.eigenvalues(model.structure, gains, loop)
    assert len(mine) == len(theirs)
    distance = np.abs(mine[:, None] - theirs[None, :]) / np.maximum(1.0, np.abs(mine))[:, None]
    rows, cols = linear_sum_assignment(distance)
    assert distance[rows, cols].max() <= 1e-9
    # The similarity itself: orthogonal T, and T' A T is the block loops' matrices with nothing outside them.
    T, where = dec.transformation(model.structure)
    np.testing.assert_allclose(T.T @ T, np.eye(len(T)), atol=1e-14)
    Z = T.T @ full.A @ T
    scale = np.abs(full.A).max()
    inside = np.zeros(Z.shape, dtype=bool)
    for block, w in zip(dec.blocks, where):
        np.testing.assert_allclose(Z[np.ix_(w, w)], dec.block_loop(model.structure, gains, loop, block).A, rtol=0, atol=1e-13 * scale)
        inside[np.ix_(w, w)] = True
    for w in where[len(dec.blocks):]:
        inside[np.ix_(w, w)] = True
    assert np.abs(np.where(inside, 0.0, Z)).max() <= 1e-13 * scale
    return dec, full


@pytest.mark.parametrize("design", ["closed_form", "tuned"])
def test_modal_loops_are_exact_on_the_worksheet_vehicle(design):
    problem = worksheet()
    model = loop_model(problem)
    gains = _closed_form(problem) if design == "closed_form" else TUNED
    dec, _ = _assert_exact(model, vehicle_body(problem, model.plant), gains)
    assert [b.name for b in dec.blocks] == ["heave", "sway and roll", "pitch", "yaw"] and dec.force_free.shape == (12, 8)
    # The factors (35 deg cant): heave 1/cos^2 b, sway 1/sin^2 b; pitch and yaw from m l^2/12 over the module span.
    f = {m.name: m for m in dec.modes}
    b = math.radians(35)
    sum_l2 = 2 * 2 * (56.7**2 + 11.52**2 + 5.76**2)  # ft^2, 12 modules
    inertia = 4192.5 * 113.4**2 / 12
    assert f["heave"].mass_factor == pytest.approx(1 / math.cos(b) ** 2, rel=1e-12)
    assert f["sway"].mass_factor == pytest.approx(1 / math.sin(b) ** 2, rel=1e-12)
    assert f["pitch"].mass_factor == pytest.approx(12 * inertia / (math.cos(b) ** 2 * sum_l2 * 4192.5), rel=1e-12)
    assert f["yaw"].mass_factor == pytest.approx(12 * inertia / (math.sin(b) ** 2 * sum_l2 * 4192.5), rel=1e-12)
    assert [round(f[k].mass_factor, 2) for k in ("heave", "sway", "pitch", "yaw")] == [1.49, 3.04, 1.42, 2.89]
    assert f["sway"].coupled_to == ("roll",) and not f["sway"].exact_factors


def test_worksheet_inertia_factors_and_the_unstable_pitch_pair():
    """The issue's independent rebuild: pitch 0.278, yaw 0.568; the closed form's pitch pair 397.99 +- 1568.98j rad/s."""
    problem = worksheet(*WORKSHEET_INERTIA)
    model = loop_model(problem)
    gains = _closed_form(problem)
    dec, full = _assert_exact(model, vehicle_body(problem, model.plant), gains)
    f = {m.name: m.mass_factor for m in dec.modes}
    assert round(f["pitch"], 3) == 0.278 and round(f["yaw"], 3) == 0.568
    pitch = next(b for b in dec.blocks if b.name == "pitch")
    poles = dec.block_loop(model.structure, gains, list(model.loop_parameters), pitch).poles
    worst = poles[np.argmax(poles.real)]
    assert worst.real == pytest.approx(397.99, abs=0.01) and abs(worst.imag) == pytest.approx(1568.98, abs=0.01)
    assert full.spectral_abscissa == pytest.approx(worst.real, rel=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_modal_loops_are_exact_on_random_geometries(seed):
    """Random, also asymmetric, module stations, cant, width, inertias and roll spring: heave-pitch then couple (one block, r = 2)."""
    rng = np.random.default_rng(seed)
    problem = worksheet()
    model = loop_model(problem)
    p = model.plant
    symmetric = seed % 2 == 0
    half = np.sort(rng.uniform(0.5, 20.0, 6))
    X = np.concatenate([half, -half]) if symmetric else rng.uniform(-20.0, 20.0, 12)
    side = np.array([(-1.0) ** i for i in range(1, 13)])
    geo = canted_geometry(ModuleLayout(-X, -X * side, side), rng.uniform(0.2, 1.2), rng.uniform(0.5, 2.0))
    mass = p.mass * rng.uniform(0.5, 2.0)
    I = np.diag([mass, mass, *rng.uniform(0.02, 2.0, 3) * mass * 100.0])
    TT = geo.perpendicular_rows.T @ geo.perpendicular_rows
    TR = geo.perpendicular_rows.T @ geo.rail_across_rows
    loads = rng.normal(size=(5, 2))
    k = rng.uniform(0, 5e5)
    # The worksheet's body (its 12 identical modules' layout and shares) with the random geometry and inertias.
    body = dataclasses.replace(vehicle_body(problem, p), mass=mass, inertia=BodyInertia(I[3, 3], I[4, 4], "random"), geometry=geo,
                               mass_matrix=I, passive_stiffness=k * TT, passive_damping=rng.uniform(0, 5e3) * TT, load_rows=loads,
                               magnets=np.tile([p.stiffness / 12, p.current_gain / 12], (12, 1)), passive_rail=k * TR)
    gains = _closed_form(problem) if seed < 2 else TUNED
    dec, _ = _assert_exact(model, body, gains)
    if not symmetric:
        assert any(len(b.dofs) > 1 and b.axis_rows.shape[0] > 1 for b in dec.blocks)


# ---------------------------------------------------------------------- the step passing under the car
def _quotient_loop(problem, gains):
    from maglev_opt.vehicle import force_free_split, quotient

    model = loop_model(problem)
    body = vehicle_body(problem, model.plant)
    full = _full(model, body, gains)
    return quotient(full, force_free_split(body.geometry.axis_rows, 10, model.structure.n_states - 2)), body


def test_passing_step_is_the_superposition_of_shifted_single_module_steps():
    """Independent: each module's own step from t = 0 by analysis.simulate, shifted by its arrival and summed, exactly."""
    from maglev_opt.analysis.responses import Scenario, simulate
    from maglev_opt.vehicle import passing_step

    problem = worksheet()
    system, body = _quotient_loop(problem, TUNED)
    station = body.geometry.positions[:, 0]
    arrival = (station.max() - station) / 138.9
    heights = np.linspace(0.001, 0.002, 12)
    passing = passing_step(system, arrival, heights, 0.3, samples_per_second=4000.0)
    singles = []
    for i in range(12):
        u = np.zeros(len(system.input_names))
        u[system.input_names.index(f"g{i + 1}")] = heights[i]
        singles.append(simulate(system, Scenario(f"g{i + 1}", (0.0, 0.3), (tuple(u), tuple(u)))))
    rows = [system.output_names.index(o) for o in ("gap_error_1", "gap_error_7", "coil_2", "coil_12", "z")]
    for t in (0.0, 0.01, 0.1234, float(arrival[5]), 0.29):
        k = int(np.argmin(np.abs(passing.t - t)))
        tk = passing.t[k]
        expected = sum(r.exact(tk - arrival[i]) for i, r in enumerate(singles) if tk >= arrival[i])
        expected = expected if not np.isscalar(expected) else np.zeros(len(system.output_names))
        np.testing.assert_allclose(passing.y[k, rows], expected[rows], rtol=1e-8, atol=1e-12 * np.abs(passing.y[:, rows]).max())
    # The peak is refined, never below the largest sample.
    t_pk, v_pk = passing.peak("coil_1")
    assert abs(v_pk) >= np.abs(passing.y[:, system.output_names.index("coil_1")]).max()
    # Every module's peaks at once (the vehicle's limits) are each module's own peak, to the bit.
    names = [f"{what}_{i + 1}" for what in ("gap_error", "coil") for i in range(12)]
    assert passing.peaks(names) == {name: passing.peak(name) for name in names}


def test_model_set_carries_each_vehicle_mode_with_its_passive_spring():
    from maglev_opt.model.uncertainty import UncertaintyBox, model_set

    box = UncertaintyBox((0.8, 1.1), (0.9, 1.1), (0.9, 1.1))
    base = model_set(box)
    both = model_set(box, [3.0], [0.3])
    assert both[:len(base)] == base and len(both) == 2 * len(base)
    for (m, k, i), (m2, k2, i2) in zip(base, both[len(base):]):
        assert m2 == pytest.approx(3.0 * m) and k2 == pytest.approx(k - 0.3 * m) and i2 == i
    loaded = model_set(box, [3.0], [0.3], [2.0])
    for (m, k, i), (m2, k2, i2) in zip(base, loaded[len(base):]):
        assert (m2, k2, i2) == pytest.approx((1.5 * m, (k - 0.3 * m) / 2, i / 2))


def test_tuner_model_set_names_every_vehicle_mode():
    from maglev_opt.design.tuning import Tuner
    from maglev_opt.vehicle import tuning_modes

    problem = worksheet()
    modes = tuning_modes(problem)
    assert [m.name for m in modes] == ["heave", "sway", "pitch", "yaw"]
    assert [m.scenarios for m in modes] == [("gust",), (), (), ()]
    tuner = Tuner(problem, vehicle_modes=modes)
    assert len(tuner.all_factors) == 9 * 5
    labels = [m.mode for m in tuner.models]
    assert labels == ["module loop"] * 9 + ["heave"] * 9 + ["sway"] * 9 + ["pitch"] * 9 + ["yaw"] * 9
    # The scenarios each model carries: every one in the module loop, a mode only what reaches it as it is.
    assert [m.scenarios for m in tuner.models][::9] == [None, ("gust",), (), (), ()]
    b = math.radians(35)
    sway = tuner.all_factors[18]  # the sway mode at the nominal box point: 1/sin^2(35 deg), Kz less the fringing spring
    assert sway[0] == pytest.approx(1 / math.sin(b) ** 2, rel=1e-12) and sway[1] == pytest.approx(1 - modes[1].passive_stiffness, rel=1e-12)
    heave = tuner.all_factors[9]  # 1/cos^2 b, every factor times cos b so that the car's gust enters as 1/cos b of it
    assert heave == pytest.approx((1 / math.cos(b), (1 - modes[0].passive_stiffness) * math.cos(b), math.cos(b)), rel=1e-12)
    assert tuning_modes(worksheet_faithful()) == ()  # worksheet mode: eq. 29-32 never act back on the modules


def test_heave_model_of_the_tuner_is_what_every_module_sees_under_the_gust_on_the_car():
    """Without the eddy-current damping, heave is exactly the tuner's heave model: same gap error and coil under the car's gust."""
    from maglev_opt.analysis.responses import simulate, worksheet_scenarios
    from maglev_opt.design.tuning import Tuner
    from maglev_opt.model.magnet import OperatingPoint
    from maglev_opt.vehicle import tuning_modes

    problem = worksheet("vehicle.roll_damping=0")
    model = loop_model(problem)
    p = model.plant
    tuner = Tuner(problem, vehicle_modes=tuning_modes(problem))
    fm, fk, fi = next(m for m in tuner.models if m.mode == "heave").factors
    single = model.closed_loop(TUNED, OperatingPoint(p.mass * fm, p.stiffness * fk, p.current_gain * fi, "heave"))
    gust = worksheet_scenarios(problem)["gust"]
    mine = simulate(single, gust)
    system, _ = _quotient_loop(problem, TUNED)
    from maglev_opt.analysis.responses import Scenario

    u = tuple(gust.values[0][0] if n == "Fz" else 0.0 for n in system.input_names)
    theirs = simulate(system, Scenario("gust", gust.times, (u, u)))
    for t in (0.003, 0.02, 0.05, 0.3):
        ref = mine.exact(t)
        car = theirs.exact(t)
        for i in (1, 6, 12):
            assert car[system.output_names.index(f"gap_error_{i}")] == pytest.approx(ref[single.output_names.index("gap_error")], rel=1e-7)
            assert car[system.output_names.index(f"coil_{i}")] == pytest.approx(ref[single.output_names.index("coil_ampere_turns")], rel=1e-7)


@pytest.mark.slow
def test_worksheet_inertia_never_gives_an_optimal_decentralized_design(capsys):
    """Item 7: with 882,500 slug ft^2 the tuner's model set holds the pitch mode at 0.278; no 'optimal', exit 1, the mode named."""
    import json

    from problems import WORKSHEET

    code = main(["tune", str(WORKSHEET), "--json", "--set", WORKSHEET_INERTIA[0], "--set", WORKSHEET_INERTIA[1],
                 "--set", "tune.max_iterations=40", "--set", 'controller.structure="decentralized"', "--set", "tune.starts=1"])
    captured = capsys.readouterr()
    assert code == 1
    assert "the pitch mode (mass factor 0.278)" in captured.err and "yaw mode (mass factor 0.568)" in captured.err
    result = json.loads(captured.out)
    assert result["status"] != "optimal" and result["gains"] is not None
    assert {m["mode"] for m in result["models"]} == {"module loop", "heave", "sway", "pitch", "yaw"}
    assert min(m["mode_factor"] for m in result["models"]) == pytest.approx(0.2784, abs=1e-4)


# ---------------------------------------------------------------------- the force-free integrators at speed
def test_frequency_integral_agrees_with_the_ride_models_lyapunov_solution():
    """The quadrature and PSD convention of the wander figure, on a delay-free output the ride model solves exactly."""
    from maglev_opt.vehicle import frequency_rms, ride_model, ride_quality

    problem = worksheet()
    system, _ = _quotient_loop(problem, TUNED)
    ride = problem.section("ride")
    f = math.cos(math.radians(35))
    rm = ride_model(system, {f"g{i + 1}": f for i in range(12)}, {"rms_gap_error": "gap_error_1", "rms_coil_current": "coil_1"}, "ddz",
                    ride.speed, ride.roughness, ride.cutoff)
    exact = ride_quality(rm, ride, monte_carlo=False).exact
    cols = [system.input_names.index(f"g{i + 1}") for i in range(12)]
    rows = [system.output_names.index("gap_error_1"), system.output_names.index("coil_1")]
    u = np.zeros(len(system.input_names))
    u[cols] = f

    def response(w):
        return np.array([(system.C @ np.linalg.solve(1j * wk * np.eye(len(system.A)) - system.A, system.B @ u) + system.D @ u)[rows]
                         for wk in w])

    rms = frequency_rms(response, ride.speed, ride.roughness, ride.cutoff, np.logspace(-5, 6, 3001))
    assert rms[0] == pytest.approx(exact["rms_gap_error"], rel=1e-4)
    assert rms[1] == pytest.approx(exact["rms_coil_current"], rel=1e-4)


def test_the_seeded_monte_carlo_ride_does_not_depend_on_lapacks_eigenvector_signs(monkeypatch):
    """The noise's covariance root is the principal (symmetric) one: the same seed draws the same realization whatever
    signs and basis LAPACK gives the eigenvectors (a different BLAS build moved the estimate by 0.3 % before)."""
    from maglev_opt.vehicle import _ride, ride_model

    problem = worksheet()
    system, _ = _quotient_loop(problem, TUNED)
    ride = problem.section("ride")
    f = math.cos(math.radians(35))
    rm = ride_model(system, {f"g{i + 1}": f for i in range(12)}, {"rms_gap_error": "gap_error_1"}, "ddz",
                    ride.speed, ride.roughness, ride.cutoff)

    def run():
        return _ride.monte_carlo_rms(rm, runs=20, duration=0.5, step=ride.monte_carlo_step, seed=7)

    plain = run()
    eigh = np.linalg.eigh

    def flipped(S):
        w, V = eigh(S)
        return w, V * np.where(np.arange(len(w)) % 2, -1.0, 1.0)  # every other eigenvector's sign flipped: still an eigh

    monkeypatch.setattr(_ride.np.linalg, "eigh", flipped)
    again = run()
    for name in plain:
        assert again[name] == pytest.approx(plain[name], rel=1e-10), name
    L = _ride._psd_sqrt(rm.covariance())
    np.testing.assert_allclose(L, L.T, rtol=0, atol=1e-12 * np.abs(L).max())
    np.testing.assert_allclose(L @ L, rm.covariance(), rtol=0, atol=1e-9 * np.abs(rm.covariance()).max())


def test_the_force_free_rates_are_the_same_in_every_basis_of_the_marginal_modes():
    """The rates are 2-norms of N^T(...): any orthonormal basis N of the eight force-free integrators (LAPACK picks one)
    gives the same figures; the largest component, reported before, moved by 6 % between two BLAS builds."""
    from maglev_opt.vehicle import force_free_split, force_free_wander

    problem = worksheet()
    model = loop_model(problem)
    body = vehicle_body(problem, model.plant)
    full = _full(model, body, TUNED)
    split = force_free_split(body.geometry.axis_rows, 10, model.structure.n_states - 2)
    arrival = (body.geometry.positions[:, 0].max() - body.geometry.positions[:, 0]) / 138.9
    f = math.cos(math.radians(35))
    rotation, _ = np.linalg.qr(np.random.default_rng(3).standard_normal((len(split.integrators),) * 2))
    T = split.T.copy()
    T[:, split.integrators] = split.T[:, split.integrators] @ rotation
    rotated = dataclasses.replace(split, T=T)
    a, b = (force_free_wander(full, s, arrival, f, 138.9, 1e-8, 0.05) for s in (split, rotated))
    assert b["force_free_rate_single_module_offset"] == pytest.approx(a["force_free_rate_single_module_offset"], rel=1e-9)
    assert a["force_free_rate_single_module_offset"] > 1.0 and b["force_free_rate_at_zero_frequency"] <= 1e-9 * b["force_free_rate_single_module_offset"]
    np.testing.assert_allclose(b["rms_force_free_sc_ampere_turns"], a["rms_force_free_sc_ampere_turns"], rtol=1e-9)


def test_force_free_wander_is_bounded_at_speed_and_its_transfer_is_the_full_loops():
    from maglev_opt.vehicle import force_free_split, force_free_wander

    problem = worksheet()
    model = loop_model(problem)
    body = vehicle_body(problem, model.plant)
    full = _full(model, body, TUNED)
    split = force_free_split(body.geometry.axis_rows, 10, model.structure.n_states - 2)
    station = body.geometry.positions[:, 0]
    arrival = (station.max() - station) / 138.9
    f = math.cos(math.radians(35))
    out = force_free_wander(full, split, arrival, f, 138.9, 1e-8, 0.05)
    assert out["bounded"] and out["force_free_rate_at_zero_frequency"] <= 1e-9 * out["force_free_rate_single_module_offset"]
    # Front and rear pairs wander most (they meet the rail 0.25 s apart); the force-free part is most of it.
    rms = np.array(out["rms_force_free_sc_ampere_turns"])
    assert rms[0] > rms[2] and rms[0] == pytest.approx(rms[6], rel=1e-9)
    # Independent of the quotient algebra: N'(jw - A)^-1 B u of the full, singular-at-0 loop, at a few frequencies.
    N = split.internal
    cols = [full.input_names.index(f"g{i + 1}") for i in range(12)]
    Tk = split.T[:, split.kept]
    A_q, B_q = Tk.T @ full.A @ Tk, Tk.T @ full.B
    for w in (0.3, 7.0, 150.0):
        u = np.zeros(len(full.input_names), dtype=complex)
        u[cols] = f * np.exp(-1j * w * arrival)
        direct = N.T @ np.linalg.solve(1j * w * np.eye(len(full.A)) - full.A, full.B @ u)
        z = np.linalg.solve(1j * w * np.eye(len(A_q)) - A_q, B_q @ u)
        via_quotient = N.T @ (full.A @ (Tk @ z) + full.B @ u) / (1j * w)
        np.testing.assert_allclose(via_quotient, direct, rtol=1e-7, atol=1e-12 * np.abs(direct).max())
