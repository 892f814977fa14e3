"""The digital controller of a normal-conducting magnet (issue #32): its sampled loop, its chopper law (saturation and
anti-windup), its C and the proofs, each held to something independent: the circuit written here in the current form and
discretized by scipy, the continuous loop's poles, the circuit's own equation, and fixed points worked out by hand."""

from __future__ import annotations

import dataclasses
import math
import shutil

import numpy as np
import pytest
import scipy.linalg
from test_normal_conducting import URBAN_MODULE, urban

from maglev_opt.analysis.responses import worksheet_scenarios
from maglev_opt.analysis.sampled import LinearOutputs, simulate_sampled
from maglev_opt.design.analytic import closed_form_of
from maglev_opt.design.digital import digital_law
from maglev_opt.jobs.designs import resolve_design
from maglev_opt.jobs.export import export_study
from maglev_opt.model.loop_model import loop_model
from maglev_opt.model.sampled import ChopperLaw, ControlLaw, chopper_law, sampled_loop

#: The urban module on a voltage-driven chopper (no inner current loop): the coil's own L/R = 1.5 ohm / 4 mH = 375 rad/s
#: is its current's bandwidth, so the loop is posed at 8 Hz.
VOLTAGE_DRIVE = (URBAN_MODULE.replace('current_loop_bandwidth = "200 Hz"', 'current_loop = false\ninductance = "4 mH"')
                 .replace('bandwidth = "15 Hz"', 'bandwidth = "8 Hz"'))
SAMPLED = '\n[controller]\nsample_rate = "4 kHz"\n'


def _gains(problem):
    model = loop_model(problem)
    return list(closed_form_of(model, problem.spec.damping, problem.spec.bandwidth).gains.vector)


# ------------------------------------------------------------------------------------------------ the sampled loop
@pytest.mark.parametrize("drive", ["current loop", "voltage drive"])
def test_the_sampled_loop_is_the_circuit_in_current_form_discretized_by_scipy(tmp_path, drive):
    """The closed loop's eigenvalues equal those of the loop built here: the magnet's current (not the flux) as the state,
    I' = wc (Ic - I) - (Kz / KIc) v (a voltage drive: L0 I' = V - R I - L0 (I0 / z0) v), first-order sensors, scipy's
    expm for the zero-order hold, one sample of computation delay, the PI by its coefficients. To 1e-10."""
    problem = urban(tmp_path, 'loop.delay="0 s"', text=VOLTAGE_DRIVE if drive == "voltage drive" else URBAN_MODULE)
    model = loop_model(problem)
    gains = _gains(problem)
    loop = sampled_loop(model, 4000.0, 1)
    law = digital_law(problem, gains, loop.period, None)
    p, coil = model.plant, model.coil
    m, Kz, KIc = p.mass, p.stiffness, p.current_gain
    wc, r, ws = coil.current_bandwidth, coil.resistance / coil.turns, model.loop_parameters[1]
    c = Kz / KIc
    # states (x, v, I, gap sensor, velocity sensor, acceleration sensor); input the chopper's command
    a_row = np.array([Kz, 0.0, KIc, 0, 0, 0]) / m
    A = np.zeros((6, 6))
    A[0, 1] = 1.0
    A[1] = a_row
    A[2, 2], A[2, 1] = -wc, -c
    raw = np.vstack([[-1.0, 0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0, 0], a_row])
    A[3:] = ws * raw
    A[3:, 3:] -= ws * np.eye(3)
    B = np.zeros((6, 1))
    B[2, 0] = wc if coil.current_loop else 1.0 / coil.inductance * coil.turns  # ampere-turns per second per volt: N / L0
    n = 6
    M = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, n + 1))]]) * loop.period)
    Phi, Gam = M[:n, :n], M[:n, n:]
    # the law: e = gap - Kv v - Ka a (sensors); command Ic = Kf (1 + fb) e + Kf x3, held one sample later (times R on a
    # voltage drive)
    k = 1.0 if coil.current_loop else r
    Ka, Kv, _, Kf = gains
    e_row = np.concatenate([[0, 0, 0], [1.0, -Kv, -Ka]])
    big = np.zeros((n + 2, n + 2))  # (analog, x3, command held next)
    big[:n, :n], big[:n, n + 1:] = Phi, Gam
    big[n, :n], big[n, n] = law.increment * e_row, 1.0
    big[n + 1, :n], big[n + 1, n] = k * Kf * (1 + law.feedthrough) * e_row, k * Kf
    # the tool's buffer also keeps the command held before the last (read by a sensor with a direct term, which these
    # have not): one more eigenvalue, at 0
    want = np.sort_complex(np.append(np.linalg.eigvals(big), 0.0))
    got = np.sort_complex(loop.closed_loop(law).poles)
    assert np.max(np.abs(got - want)) <= 1e-10


def test_the_sampled_loop_tends_to_the_continuous_loop_as_the_rate_grows(tmp_path):
    """Without a sensor lag or a delay and with no computation delay, the sampled loop's slowest decay, log|z| / T, is the
    continuous loop's spectral abscissa to O(T): within 1e-3 of it at 100 kHz and 10 times closer than at 10 kHz."""
    problem = urban(tmp_path, 'loop.delay="0 s"', 'loop.sensor_bandwidth="0 Hz"')
    model = loop_model(problem)
    gains = _gains(problem)
    abscissa = model.closed_loop(gains).spectral_abscissa
    errors = []
    for fs in (1e4, 1e5):
        loop = sampled_loop(model, fs, 0)
        rho = np.max(np.abs(loop.closed_loop(digital_law(problem, gains, loop.period, None)).poles))
        errors.append(abs(math.log(rho) * fs - abscissa) / abs(abscissa))
    assert errors[1] <= 1e-3 and errors[1] <= errors[0] / 9


def test_a_volt_on_the_voltage_drive_is_the_circuits_current_rate(tmp_path):
    """The analog side of a voltage-driven chopper takes volts: at rest one volt drives the current at N / L0 ampere-turns
    per second (L0 dI/dt = V), and the voltage output is that volt."""
    problem = urban(tmp_path, text=VOLTAGE_DRIVE)
    model = loop_model(problem)
    loop = sampled_loop(model, 4000.0, 1)
    names = loop.output_names
    rate = loop.Do[names.index("current_rate"), 0]
    assert rate == pytest.approx(model.coil.turns / model.coil.inductance, rel=1e-12)
    assert loop.Do[names.index("voltage"), 0] == pytest.approx(1.0, rel=1e-12)
    assert loop.B[2, 0] == pytest.approx(model.coil.turns / model.coil.inductance, rel=1e-12)  # the flux state's rate


# ------------------------------------------------------------------------------------------------ the chopper's law
def _law(chopper: ChopperLaw, anti_windup=True) -> ControlLaw:
    return ControlLaw(1e-4, 2e-2, 50.0, 1e4, 0.0125, 0.00625, math.inf, anti_windup, chopper)


def test_where_nothing_saturates_the_law_is_the_pi_and_the_saturating_law_is_it_bit_for_bit():
    """Inside the ranges: the held command is the PI's Kf ((1 + fb) e + x3) (R times it on a voltage drive) and the
    integrator steps by inc e, written out here (1e-12); the saturating law is the unsaturated one bit for bit (the
    saturation excess is an exact zero, so the anti-windup does not touch the linear loop)."""
    rng = np.random.default_rng(3)
    for loop_kind in (True, False):
        law = _law(ChopperLaw(0.005, loop_kind, -7640.0, 10360.0, -338.2, 261.8))
        k = 1.0 if loop_kind else 0.005
        for _ in range(200):
            x3, y = rng.normal(scale=1e-3), rng.normal(scale=(1e-3, 1e-2, 1e-1))
            e = y[0] - law.Kv * y[1] - law.Ka * y[2]
            state, held, _ = law.step(x3, y)
            assert held == pytest.approx(k * law.Kf * ((1 + law.feedthrough) * e + x3), rel=1e-12, abs=1e-12)
            assert state == pytest.approx(x3 + law.increment * e, rel=1e-12, abs=1e-15)
            assert law.step(x3, y) == law.linear().step(x3, y)


@pytest.mark.parametrize("loop_kind", [True, False])
def test_a_saturated_chopper_holds_its_range_and_the_integrator_settles_where_the_command_is_the_limit(loop_kind):
    """A constant error far beyond the range, on the urban module's chopper (R I_max = 90 V well under V_max = 300 V):
    every held command is within its range exactly, the current command on the current loop, the voltage alone on the
    voltage drive (which reaches V_max - R I0 = 261.8 V, far beyond R (I_max - I0) = 51.8 V); with back-calculation x3
    settles where the held command is the PI's own, Kf x3 = the upper current, or (V_max - R I0) / R (the fixed point of
    x3 + inc e_hat, worked by hand); without it, it grows as inc e k."""
    chopper = ChopperLaw(0.005, loop_kind, -7640.0, 10360.0, -338.2, 261.8)
    law, plain = _law(chopper), _law(chopper, anti_windup=False)
    y = (0.05, 0.0, 0.0)  # e = 5 cm
    x3 = x3_plain = 0.0
    for _ in range(20000):
        x3, held, _ = law.step(x3, y)
        x3_plain, *_ = plain.step(x3_plain, y)
        low, high = (chopper.current_low, chopper.current_high) if loop_kind else (chopper.voltage_low, chopper.voltage_high)
        assert low <= held <= high
    settled = (chopper.current_high if loop_kind else chopper.voltage_high / chopper.resistance) / law.Kf
    assert x3 == pytest.approx(settled, rel=1e-9)
    assert x3_plain == pytest.approx(20000 * law.increment * 0.05, rel=1e-9)
    assert held == (chopper.current_high if loop_kind else chopper.voltage_high)


@pytest.mark.parametrize("loop_kind", [True, False])
def test_the_modal_chopper_law_back_calculates_through_the_allocation(loop_kind):
    """Three channels on five magnets (a random orthonormal W), errors large enough to saturate some magnets: each
    channel's integrator step is inc e_hat with Kf ((1 + fb) e_hat + x3) = (W Ic')_j, Ic' the current each magnet's held
    command stands for (the held current, or the held voltage over R), written out here (1e-9)."""
    from maglev_opt.model.sampled import VehicleLaw

    rng = np.random.default_rng(7)
    W = np.linalg.qr(rng.normal(size=(5, 3)))[0].T
    chopper = ChopperLaw(0.005, loop_kind, -7640.0, 10360.0, -338.2, 261.8)
    loops = tuple(ControlLaw(1e-4 * (1 + j), 2e-2, 50.0 + 10 * j, 1e4 * (1 + j), 0.0125, 0.00625) for j in range(3))
    law = VehicleLaw(loops, W, math.inf, True, chopper)
    saturated = 0
    for _ in range(50):
        state = rng.normal(scale=0.3, size=3)
        gaps, vel, acc = rng.normal(scale=3.0, size=5), rng.normal(scale=0.1, size=5), rng.normal(scale=1.0, size=5)
        nxt, held, _ = law.step(state, gaps, vel, acc)
        achieved = held if loop_kind else held / chopper.resistance
        saturated += int(np.sum(law.saturated(held, _)))
        for j, ch in enumerate(loops):
            e_hat = (nxt[j] - state[j]) / ch.increment
            assert ch.Kf * ((1 + ch.feedthrough) * e_hat + state[j]) == pytest.approx(W[j] @ achieved, rel=1e-9, abs=1e-9)
    assert saturated > 0


def test_the_chopper_of_a_coil_is_its_range_in_deviations(tmp_path):
    """The law's ranges are the coil's whole current in [0, I_max] and the chopper's voltage in [-V_max, V_max], as
    deviations from the operating point (I0, R I0)."""
    problem = urban(tmp_path)
    coil = loop_model(problem).coil
    ch = chopper_law(coil)
    N, I0, R = coil.turns, coil.bias_current, coil.resistance
    assert (ch.current_low, ch.current_high) == pytest.approx((-N * I0, N * (coil.current_limit - I0)), rel=1e-15)
    assert (ch.voltage_low, ch.voltage_high) == pytest.approx((-coil.voltage_limit - R * I0, coil.voltage_limit - R * I0), rel=1e-15)
    assert ch.resistance == pytest.approx(R / N, rel=1e-15) and ch.current_loop


# ------------------------------------------------------------------------------------------------ the export, end to end
needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler 'cc' on PATH")


@needs_cc
@pytest.mark.slow
@pytest.mark.parametrize("drive", ["current loop", "voltage drive"])
def test_the_export_of_a_normal_conducting_module_is_proven_equal_to_its_law(tmp_path, drive):
    """The module's export: the C's double build is the Python law at every sample of every scenario (0), the float build
    the float32 law (and within its bound of the double loop), the Cortex-M4F build word for word where QEMU is installed;
    the sampled limits are the magnet's own, and the C's README names the chopper's command."""
    # the current loop's closed form, discretized, is stable at every model of the set with a 0.25 ms delay (not at 0.5 ms)
    overrides = () if drive == "voltage drive" else ('loop.delay="0.25 ms"',)
    problem = urban(tmp_path, *overrides, text=(VOLTAGE_DRIVE if drive == "voltage drive" else URBAN_MODULE) + SAMPLED)
    controller = resolve_design(problem, "analytic")
    # the voltage drive's discretized closed form misses Ms (2.14 against 2): the design tuned for sampling is the C
    retune = "when_needed" if drive == "voltage drive" else "never"
    result = export_study(problem, controller, tmp_path / "export", sweep=False, retune=retune, car=False)
    missed = {row["key"]["kind"] for row in result.limits if not row["satisfied"]}
    if drive == "voltage drive":
        assert result.status == "ok" and not missed and result.exported == "tuned_for_sampling"
    else:  # the closed form at 15 Hz loses its margins to the sampling: the verdict says so, the proofs still hold
        assert result.status == "limits_not_met" and "Ms" in missed
    host = result.host
    assert host["status"] == "passed" and host["max_relative_error"] == 0.0
    assert all(row["float_vs_python_float32"] == 0.0 for row in host["scenarios"].values())
    assert result.target["status"] in ("passed", "skipped")
    if result.target["status"] == "passed":
        assert result.target["max_ulp"] == 0
    assert result.limits[0]["key"]["kind"] == "spectral_radius" and result.limits[0]["satisfied"]
    kinds = {row["key"]["kind"] for row in result.limits}
    assert {"current_swing", "voltage", "flux_density", "current_rate"} <= kinds and "coil_current" not in kinds
    readme = (tmp_path / "export" / "README.md").read_text()
    assert ("casadi_real *voltage, casadi_real *current" in readme) == (drive == "voltage drive")
    assert ("casadi_real *current, casadi_real *integral" in readme) == (drive == "current loop")
    assert result.law["chopper"]["current_loop"] == (drive == "current loop")


def test_the_saturation_count_reads_the_chopper_range():
    """ChopperLaw.saturated: the current command at either end of its range, and on a voltage drive the voltage too."""
    ch = ChopperLaw(0.01, False, -1000.0, 1000.0, -5.0, 5.0)
    assert list(ch.saturated([5.0, 1.0, -5.0], [500.0, 100.0, -500.0])) == [True, False, True]
    assert list(dataclasses.replace(ch, current_loop=True).saturated([1000.0, 999.0, -1000.0], [0, 0, 0])) == [True, False, True]


def test_the_voltage_just_after_each_new_command_is_read_exactly(tmp_path):
    """The voltage and the current's rate jump when the hold takes a new command (the inner loop's L0 wc (Ic - dI)), so the
    samples at t_k^- do not see their largest values. With a delay of 1.2 samples (the new command at t_k + 0.2 T), the
    right limit at every period equals the analog side integrated over the split by scipy's expm from the state at the
    sample, with the early command held, and then read with the late one (1e-12 of the peak); the linear loop's right-limit
    rows give the same numbers (1e-9); and the voltage's peak there is larger than at the samples."""
    problem = urban(tmp_path, 'loop.delay="0.3 ms"')
    model = loop_model(problem)
    gains = _gains(problem)
    loop = sampled_loop(model, 4000.0, 1)
    assert loop.hold_lag == 2 and loop.split == pytest.approx(0.05e-3)
    law = digital_law(problem, gains, loop.period, None).linear()
    step = worksheet_scenarios(problem)["step"]
    r = simulate_sampled(loop, law, step, horizon=0.05)
    n, nh = loop.n_analog, loop.n_held
    aug = np.zeros((n + nh + 4, n + nh + 4))
    aug[:n, :n], aug[:n, n:n + nh + 2], aug[n + nh:n + nh + 2, n + nh + 2:] = loop.A, loop.B, np.eye(2)
    E = scipy.linalg.expm(aug * loop.split)[:n]
    lag, c = loop.hold_lag, r.commands
    brute = []
    for k in range(len(r.t) - 1):
        early = c[k - 1 - lag] if k - 1 - lag >= 0 else np.zeros(nh)
        late = c[k - lag] if k - lag >= 0 else np.zeros(nh)
        x = E @ np.concatenate([r.analog[k], early, r.inputs[k], r.slopes[k]])
        brute.append(loop.outputs(x, late, r.inputs[k] + loop.split * r.slopes[k]))
    brute = np.array(brute)
    scale = np.max(np.abs(brute), axis=0)
    assert np.max(np.abs(r.right - brute) / scale) <= 1e-12
    rows = LinearOutputs(loop, law, right_limits=True).of(step, 0.05)
    names = loop.output_names
    assert np.max(np.abs(rows[:-1, len(names):] - r.right) / scale) <= 1e-9
    v = names.index("voltage")
    assert np.max(np.abs(r.right[:, v])) > 1.05 * np.max(np.abs(r.y[:, v]))
    assert r.peak("voltage")[1] == np.max(np.abs(r.right[:, v]))
