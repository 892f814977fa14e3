"""The modal controller made digital: its step against independent forms of the law, its C on the host and the
Cortex-M4, its per-channel sampled analysis, and `maglev-opt export` on a modal problem."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil

import numpy as np
import pytest

from maglev_opt.analysis.responses import worksheet_scenarios
from maglev_opt.analysis.sampled import simulate_sampled
from maglev_opt.cli.main import main
from maglev_opt.codegen import HOST_TOLERANCE, flop_count, generate_step, host_proof, target_proof, target_toolchain
from maglev_opt.design.digital import tustin_law
from maglev_opt.design.digital_controller import digital_controller
from maglev_opt.errors import UsageError
from maglev_opt.jobs.designs import resolve_design
from maglev_opt.model.sampled import ChannelLoops, ControlLaw, VehicleLaw
from problems import WORKSHEET, worksheet

SHORT = ('vehicle.horizon="0.1 s"', 'scenarios.gust.horizon="0.05 s"', 'scenarios.descent.horizon="0.05 s"', 'scenarios.step.horizon="0.05 s"')
MODAL = ("controller.structure=modal", *SHORT)
LIMIT = 15000.0

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler 'cc' on PATH")


@pytest.fixture(scope="module")
def modal():
    """The modal problem's closed-form design per channel, made digital at 4 kHz."""
    problem = worksheet(*MODAL)
    controller = resolve_design(problem, "analytic")
    digital = digital_controller(problem, controller, 4000.0)
    assert digital.law.coil_limit == LIMIT and digital.law.anti_windup and not digital.local
    assert digital.c_law is digital.law and isinstance(digital.plant, ChannelLoops)
    return problem, controller.channels, digital.loops, digital.law, digital.plant


def _matrix_form(law: VehicleLaw, state, gaps, velocities, accelerations):
    """The modal law written as matrices (an independent implementation of VehicleLaw.step)."""
    W = law.rows
    Ka, Kv, Kf, inc, fb = (np.array([getattr(c, k) for c in law.loops]) for k in ("Ka", "Kv", "Kf", "increment", "feedthrough"))
    e = W @ gaps - Kv * (W @ velocities) - Ka * (W @ accelerations)
    coil = np.clip(W.T @ (Kf * e), -law.coil_limit, law.coil_limit)
    e_hat = (W @ coil) / Kf if law.anti_windup else e
    return state + inc * e_hat, coil, W.T @ (Kf * (state + fb * e_hat))


def test_modal_law_equals_its_matrix_form_saturated_or_not(modal):
    _, _, _, law, _ = modal
    rng = np.random.default_rng(7)
    saturated = 0
    for scale in (1e-4, 1e-3, 1e-2):  # the largest drives modules past the limit
        for _ in range(20):
            args = (rng.normal(size=law.n_channels) * 1e-4, rng.normal(size=12) * scale, rng.normal(size=12) * 10 * scale,
                    rng.normal(size=12) * 100 * scale)
            got, want = law.step(*args), _matrix_form(law, *args)
            for a, b in zip(got, want):
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b)))
            saturated += int(np.any(np.abs(got[1]) == LIMIT))
    assert saturated > 0  # the saturated branch and its anti-windup were exercised


def test_unsaturated_anti_windup_integrates_the_error_itself(modal):
    """W W^T = I: below the limit the back-calculated error is the channel's own error, as without anti-windup."""
    _, _, _, law, _ = modal
    rng = np.random.default_rng(3)
    args = (np.zeros(law.n_channels), rng.normal(size=12) * 1e-5, rng.normal(size=12) * 1e-4, rng.normal(size=12) * 1e-3)
    with_aw, without = law.step(*args), dataclasses.replace(law, anti_windup=False).step(*args)
    assert np.max(np.abs(with_aw[1])) < LIMIT
    for a, b in zip(with_aw, without):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-20)


def test_identity_rows_are_the_decentralized_law():
    """With W = I (one loop per module, one law) every module runs the one-loop ControlLaw, bit for bit, in float32 too:
    the law is then the module law (its C is one module's step), and run once per module it is the law of all."""
    one = tustin_law([6.5e-5, 0.0162, 567.2, 4.59e6], 2.5e-4, 333.0, LIMIT)
    law = VehicleLaw((one,) * 12, np.eye(12), LIMIT, True)
    assert law.module_law == one and law.c_law == one and law.c_law.signature.inputs == (("measurements", 3),)
    each = law.on_modules(one.step)
    rng = np.random.default_rng(11)
    for dtype in (np.float64, np.float32):
        for _ in range(10):
            x3, g, v, a = rng.normal(size=12) * 1e-4, rng.normal(size=12) * 3e-3, rng.normal(size=12) * 3e-2, rng.normal(size=12)
            state, coil, sc = law.step(x3, g, v, a, dtype=dtype)
            for i in range(12):
                assert (state[i], coil[i], sc[i]) == one.step(x3[i], (g[i], v[i], a[i]), dtype)
            if dtype is np.float64:
                for x, y in zip(each(x3, g, v, a), (state, coil, sc)):
                    assert np.array_equal(x, y)
    # rows that combine modules, or different laws on the modules, are a central law: one step of every module
    assert VehicleLaw((one,) * 12, np.eye(12)[::-1], LIMIT, True).module_law is None
    assert VehicleLaw((one,) * 11 + (tustin_law([6.5e-5, 0.0162, 500.0, 4.59e6], 2.5e-4, 333.0, LIMIT),), np.eye(12), LIMIT).module_law is None


def test_channel_loops_closed_by_the_modal_law_are_the_channels_own_loops(modal):
    """Unsaturated, the transform and the allocation cancel (W W^T = I): each channel of the whole closed loop is
    its own sampled loop closed by its own law."""
    problem, _, loops, law, plant = modal
    step = worksheet_scenarios(problem)["step"]
    whole = simulate_sampled(plant, law.linear(), step, step=plant.module_step(law.linear().step))
    for j, d in enumerate(loops):
        own = simulate_sampled(d.loop, d.law.linear(), step)
        for k in range(4):  # gap error, coil and superconducting ampere-turns, acceleration
            np.testing.assert_allclose(whole.y[:, 4 * j + k], own.y[:, k], rtol=0, atol=1e-11 * np.max(np.abs(own.y[:, k])))


def test_flops_and_the_step_interface(modal, tmp_path):
    _, channels, _, law, _ = modal
    generate_step(law, tmp_path, "double")
    header = (tmp_path / "maglev_step.h").read_text()
    assert "#define maglev_step_SZ_ARG 4" in header and "#define maglev_step_SZ_RES 3" in header
    assert "#define maglev_step_SZ_W 0" in header and "#define maglev_step_SZ_IW 0" in header
    # per channel 3 x (12 products, 11 sums) for W y, 2 mul 2 sub for e; per module an n-term allocation, twice;
    # per channel a 12-term back-projection, 1 div, 2 mul 2 add; every zero weight dropped
    n, m = len(channels), 12
    nonzero = int(np.count_nonzero(law.rows))
    count = flop_count(law)
    assert count["fmin"] == count["fmax"] == m and count["div"] == n
    assert count["mul"] == 3 * nonzero + 2 * n + 2 * nonzero + nonzero + 2 * n
    assert count["add"] + count["sub"] == 3 * (nonzero - n) + 2 * n + 2 * (nonzero - m) + (nonzero - n) + 2 * n


@needs_cc
def test_host_closed_loop_equals_the_python_modal_law(modal, tmp_path):
    problem, _, _, law, plant = modal
    for precision in ("double", "float"):
        generate_step(law, tmp_path / "src" / precision, precision)
    proof = host_proof(plant, law, worksheet_scenarios(problem), tmp_path / "src", tmp_path / "build")
    assert proof["status"] == "passed" and proof["max_relative_error"] <= HOST_TOLERANCE
    assert set(proof["scenarios"]) == {"gust", "descent", "step", "combined"}
    assert 0 < proof["float_max_relative_error"] <= proof["float_bound"]
    assert proof["float_vs_float32_max_relative_error"] == 0.0


@needs_cc
def test_host_proof_detects_a_wrong_modal_step(modal, tmp_path):
    """The check can fail: C whose yaw channel's Kf is off by 1e-9 does not pass as the design."""
    problem, _, _, law, plant = modal
    loops = list(law.loops)
    loops[-1] = ControlLaw(**{**loops[-1].to_dict(), "Kf": loops[-1].Kf * (1 + 1e-9)})
    wrong = dataclasses.replace(law, loops=tuple(loops))
    for precision in ("double", "float"):
        generate_step(wrong, tmp_path / "src" / precision, precision)
    proof = host_proof(plant, law, {"step": worksheet_scenarios(problem)["step"]}, tmp_path / "src", tmp_path / "build")
    assert proof["status"] == "failed" and proof["max_relative_error"] > HOST_TOLERANCE


def test_modal_design_file_needs_every_channel(tmp_path):
    problem = worksheet(*MODAL)
    bad = tmp_path / "heave_only.json"
    bad.write_text(json.dumps({"channels": {"heave": {"Ka": 1e-4, "Kv": 0.04, "Ki": 100.0, "Kf": 2e6}}}))
    with pytest.raises(UsageError, match="sway, pitch, yaw"):
        resolve_design(problem, str(bad))


def test_channel_limits_are_at_the_channels_plant(modal):
    """Each channel's check is its own loop: the heave channel's spectral radius is its loop's, not the module loop's."""
    problem, channels, loops, _, _ = modal
    for ch, d in zip(channels, loops):
        assert d.loop.plant == ch.plant
        rho = next(r for r in d.limits if r["name"] == "spectral_radius")
        assert rho["value"] >= d.spectral_radius  # worst over the channel's models, which include its nominal plant
        assert rho["model"] >= 0


@pytest.mark.slow
def test_modal_cortex_m4_build_under_qemu_equals_the_float32_law(modal, tmp_path):
    reason = target_toolchain()
    if reason is not None:
        pytest.skip(reason)
    problem, _, _, law, plant = modal
    generate_step(law, tmp_path / "src" / "float", "float")
    proof = target_proof(plant, law, worksheet_scenarios(problem)["step"], tmp_path / "src", tmp_path / "build", steps=120)
    assert proof["status"] == "passed", proof.get("reason")
    assert proof["max_ulp"] == 0 and proof["bit_identical_steps"] == 120
    assert 0 < proof["flash"] < 16384 and proof["ram"] < 1024 and proof["stack"] is not None


@pytest.mark.slow
def test_cli_export_modal_end_to_end(tmp_path):
    problem = worksheet(*MODAL)
    controller = resolve_design(problem, "analytic")
    design = tmp_path / "modal.json"
    names = list(controller.names)
    design.write_text(json.dumps({"channels": {n: {"gains": dict(zip(("Ka", "Kv", "Ki", "Kf"), g))} for n, g in zip(names, controller.gains)}}))
    out = tmp_path / "export"
    code = main(["export", str(WORKSHEET), "--design", str(design), "--out", str(out), "--json", "--no-sweep", "--keep-discretized",
                 *sum((["--set", s] for s in MODAL), [])])
    summary = json.loads((out / "controller.json").read_text())
    assert code in (0, 1) and summary["structure"] == "modal" and set(summary["channels"]) == set(names)
    assert summary["host"]["status"] == "passed" and summary["host"]["max_relative_error"] <= HOST_TOLERANCE
    # every channel's limits are there, named by channel; the eigenvalues are the union of the channels'
    assert {r["name"].split(":")[0] for r in summary["limits"] if "car_model" not in r} == set(names)
    # and the car's per-module limits, linear and nonlinear, in every physical scenario (tests/test_export_car.py)
    assert {r["car_model"] for r in summary["limits"] if "car_model" in r} == {"linear", "nonlinear"}
    assert len(summary["eigenvalues"]) == sum(len(c["eigenvalues"]) for c in summary["channels"].values())
    for name, ch in summary["channels"].items():
        A = np.array(summary["channel_loops"][name]["closed_loop"]["A"])
        assert max(e["abs"] for e in ch["eigenvalues"]) == pytest.approx(np.max(np.abs(np.linalg.eigvals(A))), rel=1e-9)
        assert math.isfinite(ch["discrete"]["phase_margin"])
    assert (out / "maglev_step.c").exists() and "W^T" in (out / "README.md").read_text()
    # anti-windup with the modules' coils saturating: the step scaled until the unsaturated law's coil command peaks at
    # twice the limit (the linear law scales exactly), the integrator winding up without back-calculation
    aw = summary["anti_windup"]
    runs, limit = aw["runs"], problem.limits.coil_ampere_turns
    assert runs["unsaturated"]["peak_coil_command"] == pytest.approx(aw["scenario"]["overdrive"] * limit, rel=1e-9) or aw["scenario"]["scale"] == 1
    assert runs["unsaturated"]["peak_coil_command"] >= 2 * limit
    assert runs["anti_windup"]["peak_coil_command"] == limit and runs["anti_windup"]["samples_at_or_beyond_limit"] > 0
    assert runs["no_anti_windup"]["peak_sc_current"] > runs["anti_windup"]["peak_sc_current"]


def test_the_law_at_every_sample_at_once_is_the_step_bit_for_bit(modal):
    """step_samples (the host proof's evaluation of the Python law at every sample of a run) equals the per-sample step
    exactly, saturated and not, in double and float32 arithmetic, for the central law and the module law."""
    from maglev_opt.model.sampled import step_samples

    problem, _, loops, law, plant = modal
    rng = np.random.default_rng(7)
    K = 200
    state = rng.normal(size=(K, law.n_channels)) * 1e-3
    sensors = [rng.normal(size=(K, law.n_modules)) * s for s in (5e-3, 1e-2, 1.0)]  # large enough that some modules saturate
    one = loops[0].law
    module_state, module_sensors = rng.normal(size=(K, 1)) * 1e-3, rng.normal(size=(K, 3)) * np.array([5e-3, 1e-2, 1.0])
    for dtype in (np.float64, np.float32):
        together = step_samples(law, state, sensors, dtype)
        for k in range(K):
            each = law.step(state[k], *(s[k] for s in sensors), dtype=dtype)
            for a, b in zip(together, each):
                assert a.dtype == dtype and np.array_equal(a[k], b)
        module = step_samples(one, module_state, [module_sensors], dtype)
        for k in range(K):
            for a, b in zip(module, one.step(module_state[k, 0], module_sensors[k], dtype=dtype)):
                assert np.array_equal(a[k, 0], b)
    assert np.any(np.abs(step_samples(law, state, sensors)[1]) == law.coil_limit)  # the saturation was exercised


def test_the_stacked_channel_loops_are_each_channels_own(modal):
    """ChannelLoops advances, measures and outputs every channel at once: each channel's own SampledLoop to rounding."""
    problem, _, loops, law, plant = modal
    rng = np.random.default_rng(3)
    x = rng.normal(size=plant.n_analog)
    early, late, held = (rng.normal(size=plant.n_commands) for _ in range(3))
    w, slope = rng.normal(size=2), rng.normal(size=2)
    cuts = np.cumsum([0] + [d.loop.n_analog for d in loops])
    for j, d in enumerate(loops):
        xs, cj = x[cuts[j]:cuts[j + 1]], slice(2 * j, 2 * j + 2)
        for got, own in ((plant.advance(x, early, late, w, slope)[cuts[j]:cuts[j + 1]], d.loop.advance(xs, early[cj], late[cj], w, slope)),
                         (plant.measure(x, held, w)[3 * j:3 * j + 3], d.loop.measure(xs, held[cj], w)),
                         (plant.outputs(x, held, w)[4 * j:4 * j + 4], d.loop.outputs(xs, held[cj], w))):
            np.testing.assert_allclose(got, own, rtol=1e-14, atol=1e-14 * np.max(np.abs(own)))
