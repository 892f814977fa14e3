"""The vehicle job (``maglev-opt vehicle`` and the run's vehicle stage): 12 modules in the worksheet's form or as a coupled rigid body, the nonlinear check, ride quality, certificate."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..analysis.limits import magnet_limits
from ..analysis.responses import simulate, worksheet_scenarios
from ..analysis.robustness import pade_label
from ..certify.policy import blockwise_certificate, certify_loop
from ..display import Display, limit_pair
from ..linalg import balance
from ..model.closed_loop import StateSpace
from ..model.loop_model import VEHICLE_CORRECTIONS, LoopModel, loop_model
from ..parallel import fork_map
from ..problem import Problem
from ..results import RATE, Limit, LimitKey, first_of_extreme
from ..schema._layout import suspension_matrix
from ..vehicle import (
    CIRCUIT_UNITS,
    GAIN_NAMES,
    N_MODULES,
    NONLINEAR_UNITS,
    NONLINEAR_VEHICLE_UNITS,
    RIDE_UNITS,
    SMALL_SIGNAL_OPTIONS,
    VEHICLE_CIRCUIT_UNITS,
    BodyInertia,
    Controller,
    ForceFreeSplit,
    NonlinearVehicleModel,
    bare_controller,
    body_inertia,
    coupled_vehicle,
    decompose_modes,
    force_free_split,
    force_free_wander,
    marginal_modes,
    nonlinear_vehicle_scenarios,
    passing_step,
    quotient,
    ride_model,
    ride_quality,
    simulate_nonlinear_module,
    simulate_nonlinear_vehicle,
    small_signal_agreement,
    small_signal_scenarios,
    vehicle_body,
    vehicle_scenarios,
    worksheet_layout,
    worksheet_vehicle,
)

MOTION_UNITS = {"y": "m", "z": "m", "theta": "rad", "psi": "rad", "phi": "rad", "time": "s"}


def _peaks(response, names) -> dict:
    out = {}
    final = response.exact(response.scenario.horizon)
    found = response.peaks(names)
    for name in names:
        t, v = found[name]
        out[name] = {"peak": abs(v), "peak_signed": v, "time": t, "final": float(final[response.system.output_names.index(name)])}
    return out


def magnet_count(system: StateSpace) -> int:
    """The car's magnet (module) count: its outputs gap_error_1 .. gap_error_n (vehicle._coupled names them so)."""
    n = 0
    while f"gap_error_{n + 1}" in system.output_names:
        n += 1
    return n


def _gap_peaks(response) -> dict:
    """Peak |gap error| (the magnet's gap minus nominal, along its axis): at each module on the sample grid, the worst refined."""
    rows = [response.system.output_names.index(f"gap_error_{i + 1}") for i in range(magnet_count(response.system))]
    sampled = np.abs(response.y[:, rows]).max(axis=0)
    worst = int(np.argmax(sampled))
    t, v = response.peak(f"gap_error_{worst + 1}")
    return {"per_module_sampled": [float(x) for x in sampled], "worst_module": worst + 1, "peak": abs(v), "time": t}


def _with_relative_heave(system: StateSpace, factor) -> StateSpace:
    """Append ``z_rel``: heave minus the mean guideway height under the lifting modules (g_i = factor_i * vertical guideway).

    ``factor`` is one number for every module or one per module (``VehicleBody.vertical``); guidance magnets (factor 0)
    do not see the vertical guideway and are left out of the mean."""
    c = system.C[system.output_names.index("z")]
    d = system.D[system.output_names.index("z")].copy()
    n = magnet_count(system)
    factor = np.broadcast_to(np.asarray(factor, dtype=float), (n,))
    lifting = [i for i in range(n) if factor[i] != 0]
    for i in lifting:
        d[system.input_names.index(f"g{i + 1}")] -= 1.0 / (len(lifting) * factor[i])
    return StateSpace(system.A, system.B, np.vstack([system.C, c]), np.vstack([system.D, d]), system.state_names,
                      system.input_names, system.output_names + ("z_rel",))


@dataclass(frozen=True)
class VehicleStudy:
    """One design on the 12-module vehicle: the loop, its stability and certificate, responses, nonlinear and ride checks (SI)."""

    problem: Problem
    model: LoopModel
    controller: Controller  # the channels and their gains; ``controller.design`` names where the gains came from
    vehicle: StateSpace
    form: str  # "worksheet (eq. 29-32)" or "coupled rigid body"
    coefficients: np.ndarray | None
    cross_terms: np.ndarray | None
    responses: dict = field(repr=False)
    stability: dict = field(default_factory=dict)
    motions: dict = field(default_factory=dict)
    lift: dict = field(default_factory=dict)
    certificate: dict = field(default_factory=dict)
    nonlinear: dict = field(default_factory=dict)
    ride: dict = field(default_factory=dict)
    inertia: BodyInertia | None = None
    limits: tuple[Limit, ...] = ()  # the problem's gap and coil limits at every module in every vehicle scenario
    modes: dict = field(default_factory=dict)  # the exact modal loops of the coupled vehicle (physics mode)
    nonlinear_vehicle: dict = field(default_factory=dict)  # the 12 modules on the nonlinear magnets (physics mode)
    #: scenario -> the magnet limits' kinds the quotient could not read (their outputs see the force-free integrators)
    unread_limits: dict = field(default_factory=dict)

    @property
    def structure(self) -> str:
        return self.controller.structure

    @property
    def design(self) -> str:
        return self.controller.design

    @property
    def failures(self) -> list[str]:
        """Why this design fails on the vehicle (empty when it is stable, certified and every nonlinear scenario passed)."""
        out = []
        if not self.stability.get("stable", False):
            out.append(self.stability.get("reason", "the vehicle loop is not asymptotically stable"))
        if not self.certificate.get("certified", False):
            out.append(f"vehicle certificate: {self.certificate.get('status')}")
        out += [f"nonlinear {name}: {nonlinear_verdict(r)}" for name, r in self.nonlinear.items() if not r["passed"]]
        runs = self.nonlinear_vehicle.get("scenarios", {})
        out += [f"nonlinear vehicle {name}: {_vehicle_verdict(r)}" for name, r in runs.items() if not r["passed"]]
        agreement = self.nonlinear_vehicle.get("small_signal")
        if agreement is not None and not agreement["agrees"]:
            out.append(f"the nonlinear vehicle does not agree with the linear loop within {agreement['tolerance']:g} on small inputs")
        for scenario, kinds in self.unread_limits.items():
            out.append(f"{scenario}: the {', '.join(kinds)} limits are not read: the outputs see the decentralized controller's "
                       "force-free integrators (the magnets' currents drift with them); controller.structure = \"modal\" has none")
        show = Display(self.problem.display)
        out += [f"{c.name} = {v} (bound {b})" for c in self.limits if not c.satisfied for v, b in [limit_pair(c.value, c.bound, c.unit, show)]]
        return out

    def to_dict(self) -> dict:
        circuit = self.model.coil is not None  # a normal-conducting magnet's voltages and currents
        units = {"gains": {"Ka": "s^2", "Kv": "s", "Ki": "1/s", "Kf": "A/m"}, "motions": MOTION_UNITS,
                 "nonlinear": NONLINEAR_UNITS | (CIRCUIT_UNITS if circuit else {}), "ride": RIDE_UNITS,
                 "nonlinear_vehicle": NONLINEAR_VEHICLE_UNITS | (VEHICLE_CIRCUIT_UNITS if circuit else {}), "coefficients": "kg (heave, sway) and kg*m (pitch, yaw)", "cross_terms": "N*m/rad",
                 "lift": {"heave_per_gap": "m/m", "sway_per_gap": "m/m"}, "poles": "rad/s", "spectral_abscissa": RATE,
                 "decay_rate": RATE, "gaps": "m", "drift": {"steady_gap_error_1_per_offset": "m/m", "sc_ampere_turn_rate_per_offset": "A/(s*m)"},
                 "wander_at_speed": {"rms_sc_ampere_turns": "A", "rms_force_free_sc_ampere_turns": "A", "speed": "m/s",
                                     "force_free_rate_at_zero_frequency": "state units/s",
                                     "force_free_rate_single_module_offset": "state units/s"},
                 "inertia": {"pitch": "kg*m^2", "yaw": "kg*m^2"}, "modes": {"poles": "rad/s", "spectral_abscissa": RATE,
                 "frequency_hz": "Hz", "factors": "1", "passive_damping": "N*s/m"}, "limits": "value and bound in each limit's unit",
                 "coupling_bound": "1/s", "tolerated_coupling": "1/s", "time_s": "s"}
        poles = sorted(self.vehicle.poles, key=lambda p: (p.real, p.imag))
        return {
            "status": "failed" if self.failures else "passed", "failures": self.failures,
            "problem": self.problem.name, "source": self.problem.source, "mode": self.problem.mode,
            "form": self.form, "design": self.design, "units": units,
            "structure": self.structure,
            "gains": self.controller.gains_dict(),
            "states": len(self.vehicle.state_names),
            "poles": [{"re": float(p.real), "im": float(p.imag)} for p in poles],
            "stability": self.stability,
            "coefficients": None if self.coefficients is None else self.coefficients.tolist(),
            "cross_terms": None if self.cross_terms is None else self.cross_terms.tolist(),
            "motions": self.motions, "lift": self.lift, "certificate": self.certificate,
            "limits": [c.to_dict() for c in self.limits], "modes": self.modes,
            "nonlinear": self.nonlinear, "nonlinear_vehicle": self.nonlinear_vehicle, "ride": self.ride,
            "inertia": {"pitch": self.inertia.pitch, "yaw": self.inertia.yaw, "derivation": self.inertia.derivation},
            "corrections": list(self.model.corrections) + ([VEHICLE_CORRECTIONS[6]] if "slip 6 corrected" in self.inertia.derivation else []),
            "notes": list(self.model.notes),
            "delay_models": self.delay_models,
        }

    @property
    def delay_models(self) -> dict:
        """How the loop delay entered each block of the JSON (the passing step's limits refined to the exact delay)."""
        pade = pade_label(self.model)
        if self.model.delay <= 0:
            return {"all": pade}
        by_limit = {c.name: c.delay_model for c in self.limits if c.delay_model}
        return {"limits": by_limit or pade, "poles": f"eigenvalues of the loop with its {pade}",
                "stability": f"eigenvalues of the loop with its {pade}", "certificate": f"the loop with its {pade}",
                "motions": pade, "modes": pade, "ride": pade, "nonlinear": pade,
                "nonlinear_vehicle": f"{pade} (the controller's states)", "lift": "steady state (no delay effect)"}


def _vehicle_verdict(r: dict) -> str:
    if r.get("crashed"):
        return f"rail contact at module {r.get('failed_module')}"
    if r.get("dropped"):
        return f"module {r.get('failed_module')} dropped off the rail (gap beyond twice nominal)"
    return r.get("failure") or "failed"


def nonlinear_verdict(r: dict) -> str:
    """Why a nonlinear scenario failed, in words."""
    if r.get("crashed"):
        return "gap contact (crash)"
    if r.get("dropped"):
        return "dropped off the rail (gap beyond twice nominal)"
    return r.get("failure") or "failed"


def _mode_vector(A: np.ndarray, eigenvalue: complex) -> np.ndarray:
    """The eigenvector of A whose eigenvalue is nearest ``eigenvalue``."""
    w, X = np.linalg.eig(A)
    return X[:, int(np.argmin(np.abs(w - eigenvalue)))]


def _dominant_motion(A: np.ndarray, eigenvalue: complex, velocity_rows: list[int], inertia: np.ndarray, names,
                     vector: np.ndarray | None = None) -> dict:
    """Share of each body motion in a mode's kinetic energy (unit-free, so heave and pitch compare); ``vector``: the
    mode's eigenvector when the caller has it (else found from A)."""
    v = _mode_vector(A, eigenvalue) if vector is None else vector
    energy = inertia * np.abs(v[velocity_rows]) ** 2
    share = energy / energy.sum() if energy.sum() > 0 else energy
    return {name: float(v) for name, v in zip(names, share)}


def _stability(A: np.ndarray, scope: str, mode_shape) -> dict:
    eig = np.linalg.eigvals(A)
    sigma = float(eig.real.max())
    out = {"stable": sigma < 0, "spectral_abscissa": sigma, "scope": scope, "states": int(A.shape[0])}
    if sigma >= 0:
        worst = eig[np.argmax(eig.real)]
        worst = complex(worst.real, abs(worst.imag))
        shares = mode_shape(worst)
        main = max(shares, key=shares.get) if shares else None
        out.update(offending_eigenvalue={"re": worst.real, "im": worst.imag}, frequency_hz=worst.imag / (2 * math.pi),
                   mode_energy_shares=shares, dominant_motion=main,
                   reason=(f"the vehicle loop is unstable: eigenvalue {worst.real:.6g} +- {worst.imag:.6g}j rad/s"
                           f" ({worst.imag / (2 * math.pi):.4g} Hz), mostly {main}"))
    return out


def _coupled_certificate(vehicle: StateSpace, split: ForceFreeSplit) -> dict:
    """The decay-rate certificate of the coupled loop on the quotient by its force-free integrators, block by block."""
    Az = split.T.T @ vehicle.A @ split.T
    keep = split.kept
    pos = {j: i for i, j in enumerate(keep)}
    blocks = [np.array([pos[j] for j in split.body_block])] + [np.array([pos[j] for j in b]) for b in split.free_blocks]
    names = ["body and the force-carrying controllers"] + [f"force-free controller {k + 1}" for k in range(len(split.free_blocks))]
    started = time.perf_counter()
    Aq = Az[np.ix_(keep, keep)]
    # A power-of-two diagonal similarity (exact in floating point, block structure kept): without it
    # the coil's ampere-turn scale makes P so ill-conditioned that it tolerates no coupling at all.
    Ab, _ = balance(Aq)
    result = blockwise_certificate(Ab, blocks, names)
    result["coupling_relative"] = result["coupling_bound"] / max(float(np.linalg.norm(Ab)), 1e-300)
    result["time_s"] = time.perf_counter() - started
    result["scope"] = (f"the {len(keep)}-state quotient of the {vehicle.A.shape[0]}-state loop by its {len(split.integrators)} force-free "
                       "integrator combinations (eigenvalue 0, not certified)")
    result["quotient_states"] = int(len(keep))
    return result


def _worksheet_certificate(vehicle: StateSpace, n_module: int) -> dict:
    """Eq. 29-32 drive the body from the modules and never back (block triangular): modules certified, body inspected."""
    A = vehicle.A
    started = time.perf_counter()
    module = A[:n_module, :n_module]
    identical = all(np.array_equal(A[i * n_module:(i + 1) * n_module, i * n_module:(i + 1) * n_module], module) for i in range(N_MODULES))
    cert = certify_loop(module)
    body = A[N_MODULES * n_module:, N_MODULES * n_module:]
    body_eig = np.linalg.eigvals(body)
    return {"certified": False, "status": "not_certified", "decay_rate": None, "time_s": time.perf_counter() - started,
            "scope": "block triangular: 12 module loops (identical) drive the body (eq. 29-32), the body never acts back",
            "module_block": {"status": cert.status.value, "certified": cert.certified, "decay_rate": cert.decay_rate,
                             "identical_copies": N_MODULES if identical else 1},
            "body_block_eigenvalues": [{"re": float(z.real), "im": float(z.imag)} for z in body_eig],
            "reason": "eq. 29-32 leave heave and sway free double integrators (eigenvalue 0) and pitch and yaw undamped: "
                      "the worksheet's body is marginal whatever the modules do"}


def vehicle_study(problem: Problem, controller: Controller, *, monte_carlo: bool = True,
                  nonlinear_scenarios: tuple[str, ...] = ("gust", "descent", "step", "combined")) -> VehicleStudy:
    """Evaluate a design (a controller with gains, :func:`~maglev_opt.jobs.designs.resolve_design`) on the 12-module vehicle.

    An unstable vehicle loop is a result, not an error: it is reported with its offending
    eigenvalue and no responses or ride figures (they would be meaningless).

    Parameters
    ----------
    problem
        A validated problem; missing [vehicle] and [ride] sections take their defaults.
    controller
        The channels and their gains [Ka, Kv, Ki, Kf] (SI), one per channel. Whether some loop also drives the
        module combinations whose forces cancel on the body (the decentralized controller: their integrators are
        the car's marginal modes, certified on the quotient) follows from its rows.
    monte_carlo
        Cross-check the module's ride quality by Monte Carlo.
    nonlinear_scenarios
        Module scenarios to run on the nonlinear magnet; ``()`` also skips the 12-module vehicle on the nonlinear
        magnets (physics mode, which runs every vehicle scenario).
    """
    model = loop_model(problem)
    p = model.plant
    gains, W, names = controller.loop_gains, controller.measurement, controller.loop_names
    veh = problem.section("vehicle")
    layout = worksheet_layout(veh.front_arm, veh.middle_arm, veh.inner_arm)
    mass = veh.mass or p.mass
    inertia_of = body_inertia(veh, mass, problem.mode)
    coefficients = cross = None
    lift: dict = {}
    modes: dict = {}
    if problem.mode == "worksheet":
        body = [mass, inertia_of.pitch, inertia_of.yaw, veh.cant_angle, veh.worksheet_pitch_cant_angle, veh.worksheet_rail_stiffness]
        # Eq. 29-32: 12 identical module loops (worksheet mode builds only the module channel).
        vehicle, coefficients, cross = worksheet_vehicle(model.structure, list(controller.gains[0]), p.parameters,
                                                         list(model.loop_parameters), body, layout)
        form, factor, motion_names = "worksheet (eq. 29-32)", 1.0, ("y", "z", "theta", "psi")
        n_module = model.structure.n_states
        velocity_rows = [vehicle.state_names.index(n) for n in ("dz", "dy", "dtheta", "dpsi")]
        inertia = np.array([mass, mass, inertia_of.pitch, inertia_of.yaw])
        shape_names = ("z", "y", "theta", "psi")
        certificate = _worksheet_certificate(vehicle, n_module)
        # The worksheet's body is marginal by construction (certificate above); its responses are
        # still the worksheet's figures, so stability is judged on the module loops that drive it.
        stability = _stability(vehicle.A[:n_module, :n_module], "one module loop (12 identical copies drive the body)",
                               lambda w: {})
        stability["body"] = "marginal: free heave and sway, undamped pitch and yaw (eq. 29-32)"
        simulated, marginal = vehicle, None
    else:
        car = certified_car(problem, model, controller)
        body, vehicle = car.body, car.vehicle
        geo, mass_matrix, dof_names, n_modules = body.geometry, body.mass_matrix, body.dof_names, body.n_magnets
        dec = decompose_modes(body, p.mass, p.stiffness)
        drives_force_free = controller.drives_force_free(geo.axis_rows)
        modes = _mode_loops(dec, model, controller, drives_force_free)
        if not dec.exact:
            modes["approximate"] = ("the magnets differ (support and guidance, or their shares): each block's module "
                                    "combinations take their weighted mean magnet, so these loops approximate the coupled "
                                    "car, whose eigenvalues and certificate above are exact")
        if body.layout.frames:
            # On frames the body carries no magnet: name what holds and damps each coordinate no channel acts on. (The
            # worksheet's one, the body's roll, is named with its damping by the certificate's decay_rate_origin.)
            modes["unactuated"] = _unactuated(body, controller)
        form = "coupled rigid body" if not body.layout.frames else f"coupled body and {len(body.layout.frames)} levitation frames"
        factor, motion_names = body.vertical, dof_names
        velocity_rows = [vehicle.state_names.index(f"d{n}") for n in dof_names]
        inertia, shape_names = np.diag(mass_matrix), dof_names
        shape = lambda w: _dominant_motion(vehicle.A, w, velocity_rows, inertia, shape_names)  # noqa: E731
        if not drives_force_free:
            # No controller on the force-free combinations, so no integrator there: the full loop, no quotient.
            split, simulated = None, vehicle
            stability = _stability(vehicle.A, f"the full {vehicle.A.shape[0]}-state coupled loop (no force-free integrators)", shape)
            stability["marginal_modes"] = {"count": 0, "eigenvalue": None, "seen_in": None,
                                           "reason": f"the {controller.structure} controller drives only the {W.shape[0]} actuated combinations; the "
                                                     f"{int(dec.force_free.shape[1])} force-free ones carry no integrator"}
            certificate = _full_certificate(vehicle) if stability["stable"] else {
                "certified": False, "status": "not_certified", "decay_rate": None, "reason": stability["reason"]}
        else:
            split, simulated = car.split, car.simulated
            stability = _stability(simulated.A, f"quotient by the {len(split.integrators)} force-free integrator combinations", shape)
            groups = {"gap errors": tuple(f"gap_error_{i + 1}" for i in range(n_modules)), "body motions": dof_names,
                      "control-coil currents": tuple(f"coil_{i + 1}" for i in range(n_modules)),
                      "superconducting-coil currents": tuple(f"sc_{i + 1}" for i in range(n_modules))}
            marginal = marginal_modes(vehicle, split, groups) if stability["stable"] else {
                "count": int(len(split.integrators)), "eigenvalue": 0.0, "seen_in": None}
            stability["marginal_modes"] = marginal
            certificate = _coupled_certificate(vehicle, split) if stability["stable"] else {
                "certified": False, "status": "not_certified", "decay_rate": None, "reason": stability["reason"]}
        if certificate.get("certified"):
            certificate["decay_rate_origin"] = _decay_rate_origin(problem, model, gains, W, names, vehicle, split, body)
        if stability["stable"]:
            # Left and right gaps in unison: steady heave and sway per unit gap shift (integral action makes it exact).
            dc = _dc_gain(simulated, [f"g{i + 1}" for i in range(n_modules)])
            uniform = bool(np.all(factor == factor[0]))
            lift = {"heave_per_gap": float(dc[simulated.output_names.index("z")]), "sway_per_gap": float(dc[simulated.output_names.index("y")]),
                    "expected_heave_per_gap": 1.0 / float(factor[0]) if uniform else None}
    stability["full_loop_spectral_abscissa"] = vehicle.spectral_abscissa
    if modes:
        unstable = [m for m in modes["modes"] if m["spectral_abscissa"] >= 0]
        # The verdict is the whole loop's. A mode's loop alone is exact where the car decouples into its modes (the
        # worksheet's modules); on a frame car the couplings it leaves out can stabilize it (the Transrapid's lateral
        # group reads +2,265 1/s alone in a stable 150-state loop): a stable car has no unstable mode, and such a
        # loop is listed apart, as what it is.
        stability["unstable_modes"] = [] if stability["stable"] else [m["name"] for m in unstable]
        if stability["stable"] and unstable:
            stability["mode_loops_unstable_alone"] = {
                "modes": [m["name"] for m in unstable], "spectral_abscissa": [m["spectral_abscissa"] for m in unstable],
                "meaning": "each of these mode loops, taken alone (the couplings between modes left out), is unstable; the whole "
                           "coupled loop is stable (its spectral abscissa above), so the car has no unstable mode"}
        if unstable and "reason" in stability:
            worst = max(unstable, key=lambda m: m["spectral_abscissa"])
            detail = f", mass factor {worst['mass_factor']:.3g}" if worst.get("mass_factor") is not None else ""
            stability["reason"] += f"; the {worst['name']} mode{detail} is unstable at {worst['frequency_hz']:.4g} Hz"
    scenarios = vehicle_scenarios(problem, vehicle, factor)
    responses, motions = {}, {}
    if stability["stable"]:
        relative = _with_relative_heave(simulated, factor)
        for name, sc in scenarios.items():
            responses[name] = simulate(relative, sc, samples_per_second=500.0)
            motions[name] = _peaks(responses[name], motion_names + ("z_rel",))
            motions[name]["gaps"] = _gap_peaks(responses[name]) if "gap_error_1" in relative.output_names else None
    limits: list = []
    unread: dict = {}
    if stability["stable"] and problem.mode != "worksheet":
        passing = _passing_step(problem, relative, geo, factor)
        ride_spec = problem.section("ride")
        if split is not None:
            stability["marginal_modes"]["wander_at_speed"] = force_free_wander(
                vehicle, split, passing.arrival, factor, ride_spec.speed, ride_spec.roughness, ride_spec.cutoff)
        motions["step_passing"] = {"arrival_times": [float(t) for t in passing.arrival], "speed": problem.section("ride").speed,
                                   "height_along_axis": float(passing.heights[0])}
        limits = _module_limits(problem, {**responses, "step_passing": passing}, motions, unread)
        limits = _exact_delay_limits(problem, model, gains, W, names, body, split is not None, limits, motions)
    nonlinear = {}
    # The module check runs one module's own loop on the nonlinear magnet: a channel whose rows are single modules.
    module_gains = next((list(g) for c, g in zip(controller.channels, controller.gains) if c.per_module), None)
    if p.has_nonlinear_model and module_gains is not None:
        module_scenarios = worksheet_scenarios(problem)
        for name in nonlinear_scenarios:
            try:
                r = simulate_nonlinear_module(model.structure, module_gains, p, list(model.loop_parameters), module_scenarios[name],
                                              problem.limits.coil_ampere_turns, coil=model.coil)
            except RuntimeError as exc:  # the solver gave up: a failed scenario, recorded, and the study goes on
                nonlinear[name] = {"passed": False, "failure": str(exc), "crashed": False, "saturated": None,
                                   "min_gap": None, "peak_coil_current": None}
                continue
            nonlinear[name] = r.to_dict()
    ride_spec = problem.section("ride")
    nonlinear_vehicle = {}
    if problem.mode != "worksheet" and stability["stable"] and p.has_nonlinear_model and nonlinear_scenarios:
        nonlinear_vehicle = _nonlinear_vehicle(problem, model, body, gains, W, vehicle)
    ride = {}
    module_loop = None if module_gains is None else model.closed_loop(module_gains)  # a modal design closes no module's own loop
    if module_loop is not None and module_loop.spectral_abscissa < 0:
        outputs = {"rms_gap_error": "gap_error", "rms_coil_current": "coil_ampere_turns"}
        module_ride = ride_model(module_loop, {"g": 1.0}, outputs, "acceleration", ride_spec.speed, ride_spec.roughness, ride_spec.cutoff)
        ride["module"] = ride_quality(module_ride, ride_spec, monte_carlo=monte_carlo).to_dict()
    if problem.mode != "worksheet" and stability["stable"]:
        # On the quotient: the force-free integrators are not driven by gaps moving in unison and not seen by these outputs.
        # (A normal-conducting magnet's current sees them, so it leaves the quotient: the gap alone is read there.)
        read = {"rms_gap_error": "gap_error_1", "rms_coil_current": "coil_1"}
        v_ride = ride_model(simulated, {f"g{i + 1}": float(factor[i]) for i in range(n_modules)},
                            {k: o for k, o in read.items() if o in simulated.output_names}, "ddz",
                            ride_spec.speed, ride_spec.roughness, ride_spec.cutoff)
        ride["vehicle_heave_in_unison"] = ride_quality(v_ride, ride_spec, monte_carlo=False).to_dict()
        if body.layout.frames and not drives_force_free:
            ride["frame_body_trade"] = _ride_trade(problem, model, body, controller)
    return VehicleStudy(problem, model, controller, vehicle, form, coefficients, cross, responses, stability, motions, lift,
                        certificate, nonlinear, ride, inertia_of, tuple(limits), modes, nonlinear_vehicle, unread)


def _unactuated(body, controller: Controller) -> list[dict]:
    """Every coordinate no channel acts on (channels @ J[:, k] = 0), with the passive stiffness and damping on it: the
    secondary suspension's air springs and dampers and the magnets' fringing field."""
    J, W = body.geometry.axis_rows, controller.measurement
    out = []
    for k, name in enumerate(body.dof_names):
        if np.abs(W @ J[:, k]).max() > 1e-9 * max(float(np.abs(J).max()), 1e-300):
            continue
        stiffness, damping = float(body.passive_stiffness[k, k]), float(body.passive_damping[k, k])
        inertia = float(body.mass_matrix[k, k])
        rotation = name.split("_")[-1] in ("phi", "theta", "psi")
        entry = {"coordinate": name, "motion": body.layout.mode_name(k), "passive_stiffness": stiffness, "passive_damping": damping,
                 "held_by": "the secondary suspension" if k < 5 else "the magnets' fringing field and the secondary suspension",
                 "units": {"passive_stiffness": "N*m/rad" if rotation else "N/m", "passive_damping": "N*m*s/rad" if rotation else "N*s/m",
                           "frequency_hz": "Hz", "damping_ratio": "1"}}
        if stiffness > 0:
            # The coordinate alone on its springs (the others held still): what its own springs and dampers give it.
            entry.update(frequency_hz=math.sqrt(stiffness / inertia) / (2 * math.pi),
                         damping_ratio=damping / (2 * math.sqrt(stiffness * inertia)))
        out.append(entry)
    return out


#: The gap loops' bandwidths of the ride trade, as factors of spec.bandwidth.
TRADE_BANDWIDTHS = (0.5, 0.75, 1.0, 1.5, 2.0)


def _ride_trade(problem: Problem, model: LoopModel, body, controller: Controller) -> dict:
    """The frames' gap error against the body's acceleration at speed, as the gap loops' bandwidth moves.

    At each bandwidth (``TRADE_BANDWIDTHS`` x spec.bandwidth) every channel takes the closed form at its own plant,
    the coupled car is rebuilt and, when its eigenvalues are stable, driven by the [ride] guideway under every magnet in
    unison: the RMS gap error of the worst magnet and the body's heave acceleration (ISO 2631-1 Wk weighted). A stiffer
    gap loop makes the frames follow the guideway more closely and pass more of it to the body through the air springs.
    Eigenvalues only: no certificate is computed for these designs.
    """
    from ..design.analytic import closed_form_of
    from ..errors import DesignFailure

    spec, ride_spec = problem.spec, problem.section("ride")
    n = body.n_magnets
    guideway = {f"g{i + 1}": float(body.vertical[i]) for i in range(n)}
    points = []
    for factor in TRADE_BANDWIDTHS:
        bandwidth = spec.bandwidth * factor
        point = {"bandwidth_factor": factor, "bandwidth_hz": bandwidth / (2 * math.pi)}
        try:
            gains = [closed_form_of(model, spec.damping, bandwidth, c.plant).gains.vector for c in controller.channels]
        except DesignFailure as exc:
            points.append(dict(point, stable=False, reason=str(exc)))
            continue
        design = controller.with_gains(gains, f"closed form at {factor:g} x spec.bandwidth")
        car = _coupled_car(model, design.loop_gains, body, design.measurement, design.loop_names)
        sigma = car.spectral_abscissa
        if sigma >= 0:
            points.append(dict(point, stable=False, spectral_abscissa=sigma))
            continue
        outputs = {f"gap_error_{i + 1}": f"gap_error_{i + 1}" for i in range(n)}
        rms = ride_quality(ride_model(car, guideway, outputs, "ddz", ride_spec.speed, ride_spec.roughness, ride_spec.cutoff),
                           ride_spec, monte_carlo=False)
        gaps = [rms.exact[f"gap_error_{i + 1}"] for i in range(n)]
        worst = int(np.argmax(gaps))
        points.append(dict(point, stable=True, spectral_abscissa=sigma, rms_gap_error=gaps[worst], worst_magnet=body.layout.magnets[worst].name,
                           rms_body_acceleration=rms.exact["rms_acceleration"],
                           weighted_rms_body_acceleration=rms.exact["weighted_rms_acceleration"], comfort=rms.comfort))
    return {"what": "closed-form designs at each bandwidth on the coupled car, guideway under every magnet in unison at the "
                    "ride speed: worst magnet's RMS gap error against the body's RMS heave acceleration (eigenvalues, no certificate)",
            "speed": ride_spec.speed, "points": points,
            "units": {"bandwidth_factor": "1", "bandwidth_hz": "Hz", "spectral_abscissa": RATE, "rms_gap_error": "m",
                      "rms_body_acceleration": "m/s^2", "weighted_rms_body_acceleration": "m/s^2", "speed": "m/s"}}


def _mode_loops(dec, model: LoopModel, controller: Controller, drives_force_free: bool) -> dict:
    """Each exact modal loop's poles for the controller, with its factors.

    A block's loop carries the gains of the channels acting on its actuated combinations: the one module channel on
    every block (decentralized), or the block's own mode channels, in channel order. Force-free combinations carry a
    bare controller copy each when some loop drives them (their integrators), none otherwise.
    """
    by_name = {m.name: m for m in dec.modes}
    loop = list(model.loop_parameters)
    out = []
    for block in dec.blocks:
        acting = [list(g) for c, g in zip(controller.channels, controller.gains) if np.abs(c.rows @ block.basis).max() > 1e-9]
        if len(acting) == 1:
            block_gains = acting[0]  # one set of gains on every actuated combination of the block
        elif len(acting) == block.axis_rows.shape[0]:
            block_gains = acting  # one channel per actuated combination
        else:
            raise ValueError(f"block {block.name}: {len(acting)} channels for {block.axis_rows.shape[0]} actuated combinations")
        poles = dec.block_loop(model.structure, block_gains, loop, block).poles
        worst = poles[np.argmax(poles.real)]
        main = by_name.get(block.motions[0])
        out.append({"name": block.name, "states": int(2 * len(block.dofs) + block.axis_rows.shape[0] * (model.structure.n_states - 2)),
                    "mass_factor": main.mass_factor if main else None, "stiffness_factor": main.stiffness_factor if main else None,
                    "spectral_abscissa": float(worst.real), "frequency_hz": abs(float(worst.imag)) / (2 * math.pi),
                    "poles": [{"re": float(z.real), "im": float(z.imag)} for z in sorted(poles, key=lambda z: (z.real, z.imag))]})
    factors = [m.to_dict() for m in dec.modes]
    channels = [dict(c.to_dict(), gains=dict(zip(GAIN_NAMES, g))) for c, g in zip(controller.channels, controller.gains)]
    if not drives_force_free:
        return {"modes": out, "force_free": {"copies": 0, "poles": [],
                                             "reason": f"the {controller.structure} controller puts no controller on the force-free combinations"},
                "factors": factors, "channels": channels}
    acting = [list(g) for c, g in zip(controller.channels, controller.gains) if np.abs(c.rows @ dec.force_free).max() > 1e-9]
    bare = bare_controller(model.structure, acting[0], loop)
    return {"modes": out, "force_free": {"copies": int(dec.force_free.shape[1]),
                                         "poles": [{"re": float(z.real), "im": float(z.imag)} for z in bare]},
            "factors": factors, "channels": channels}


def _nonlinear_vehicle(problem: Problem, model: LoopModel, body, gains, channels, linear: StateSpace) -> dict:
    """The 12 modules on the nonlinear magnets in every vehicle scenario, and their agreement with ``linear`` on small inputs."""
    coil = problem.limits.coil_ampere_turns
    loop = list(model.loop_parameters)

    def run(scenario, **options):
        return simulate_nonlinear_vehicle(model.structure, gains, model.plant, loop, body, scenario, coil, channels=channels,
                                          coil=model.coil, **options)

    if NonlinearVehicleModel(model.structure, gains, model.plant, loop, body, coil, channels, model.coil).algebraic:
        # An ideal loop (no coil lag, no sensor filter) feeds the accelerometers straight through to the coil, so q''
        # solves an algebraic loop through the clipped coil; saturated, it has no solution (measured: Newton, damped or
        # not, fails on the descent of problems/sweep.toml's ideal loop), and no magnet has a coil without inductance.
        return {"skipped": "the loop is ideal (no coil lag or sensor filter): its accelerometer feedthrough makes the coil command "
                           "algebraic in the body's acceleration, which a saturating coil leaves without a solution; the "
                           "nonlinear vehicle runs on a loop with coil or sensor dynamics"}
    scenarios = nonlinear_vehicle_scenarios(problem, body)
    started = time.perf_counter()
    # Every run (the scenarios and the small-signal ones) is independent of the others: on the cores, in this order.
    # (No LMI solver runs in them: forking after Clarabel's thread pool exists is safe only for work without it.)
    small = small_signal_scenarios(scenarios)
    batch = [(sc, {}) for sc in scenarios.values()] + [(sc, SMALL_SIGNAL_OPTIONS) for sc in small.values()]
    flown = fork_map(lambda job: run(job[0], **job[1]), batch)
    runs = {name: r.to_dict() for name, r in zip(scenarios, flown)}
    made = {sc.name: r for sc, r in zip(small.values(), flown[len(scenarios):])}

    def small_run(scenario, **options):
        return made[scenario.name] if scenario.name in made and options == SMALL_SIGNAL_OPTIONS else run(scenario, **options)

    return {"scenarios": runs, "small_signal": small_signal_agreement(linear, scenarios, small_run), "time_s": time.perf_counter() - started,
            "model": "coupled rigid body (small angles), K I^2 / z^2 at every module, control coils clipped at the coil limit, "
                     "rail contact at 1 % of the nominal gap; no anti-windup (the continuous law)"}


def _passive_shares(v: np.ndarray, dof_names, state_names, body) -> dict:
    """What holds and damps one mode passively: the shares of its elastic energy q^H K q and of its dissipation
    q'^H C q' held by each passive element of the body (the frames' air springs and dampers, the magnets' fringing
    field and its eddy-current damping), from the mode's own eigenvector ``v``. The magnets' controlled force is the
    rest: where the controller acts on the mode it holds it too, and these shares say only how the passive part splits."""
    q = v[[state_names.index(n) for n in dof_names]]
    dq = v[[state_names.index(f"d{n}") for n in dof_names]]
    springs = suspension_matrix(body.layout, "stiffness") if body.layout.frames else np.zeros_like(body.passive_stiffness)
    dampers = suspension_matrix(body.layout, "damping") if body.layout.frames else np.zeros_like(body.passive_damping)
    parts = {"stiffness": {"the air springs": springs, "the magnets' fringing field": body.passive_stiffness - springs},
             "damping": {"the air springs' dampers": dampers, "the magnets' eddy-current damping": body.passive_damping - dampers}}
    out = {}
    for what, elements in parts.items():
        x = q if what == "stiffness" else dq
        energy = {name: max(float(np.real(np.conj(x) @ M @ x)), 0.0) for name, M in elements.items()}
        total = sum(energy.values())
        out[what] = {name: (e / total if total > 0 else 0.0) for name, e in energy.items()}
    return out


def _decay_rate_origin(problem: Problem, model: LoopModel, gains, channels, names, vehicle: StateSpace, split,
                       body) -> dict:
    """Which mode sets the car's decay rate, whether the controller acts on it, and what holds and damps it.

    The slowest eigenvalue of the certified loop (the quotient for a decentralized car) is named by its body motion's share
    of the kinetic energy; the controller acts on a body coordinate when its channels see it (channels @ J[:, k] != 0).
    What holds and damps it is read from its eigenvector (:func:`_passive_shares`), so the sentence is the car's own;
    how the rate moves with each assumed value is the run's sensitivity study (summary.json ``assumptions``).
    """
    axis_rows, dof_names = body.geometry.axis_rows, body.dof_names
    W = np.eye(axis_rows.shape[0]) if channels is None else np.asarray(channels)
    velocity_rows = [vehicle.state_names.index(f"d{n}") for n in dof_names]
    A = vehicle.A if split is None else quotient(vehicle, split).A
    eig = np.linalg.eigvals(A)
    slowest = eig[np.argmax(eig.real)]
    slowest = complex(slowest.real, abs(slowest.imag))
    vector = _mode_vector(vehicle.A, slowest)  # one eigendecomposition of the car for both readings of the mode
    shares = _dominant_motion(vehicle.A, slowest, velocity_rows, np.diag(body.mass_matrix), dof_names, vector)
    main = max(shares, key=shares.get)
    motion = body.layout.mode_name(dof_names.index(main))
    seen = float(np.abs(W @ axis_rows[:, dof_names.index(main)]).max()) > 1e-9 * float(np.abs(axis_rows).max())
    passive = _passive_shares(vector, dof_names, vehicle.state_names, body)

    def named(split_of: dict) -> str:
        ranked = sorted(((v, k) for k, v in split_of.items() if v >= 0.005), reverse=True)
        return " and ".join(f"{k} ({100 * v:.0f} %)" for v, k in ranked) if ranked else "nothing passive"

    def carrier(dof: str) -> str:
        return f"frame {dof.partition('_')[0]}" if "_" in dof else "the body"

    # Every motion with a tenth of the mode's kinetic energy or more, by what carries it ("the body's sway (71 %)").
    moving = sorted(((v, k) for k, v in shares.items() if v >= 0.1), reverse=True) or [(shares[main], main)]
    by_carrier: dict = {}
    for v, dof in moving:
        by_carrier.setdefault(carrier(dof), []).append(f"{body.layout.mode_name(dof_names.index(dof)).split('_')[-1]} ({100 * v:.0f} %)")
    motions = "; ".join(f"{c}'s " + " and ".join(m) for c, m in by_carrier.items())
    held, damped = named(passive["stiffness"]), named(passive["damping"])
    which = "pair" if abs(slowest.imag) > 0 else "mode (a real pole)"
    why = (f"the slowest {which} is {motions} of its kinetic energy; the controller's channels "
           + ("see it, and the magnets' controlled force acts on it beside the passive elements: " if seen
              else "do not see it (the controller does not act on it): ")
           + f"it is held by {held} and damped by {damped} (shares of its passive elastic energy and of its passive dissipation)")
    return {"eigenvalue": {"re": float(slowest.real), "im": float(slowest.imag)}, "frequency_hz": slowest.imag / (2 * math.pi),
            "motion_energy_shares": shares, "dominant_motion": main, "dominant_mode": motion,
            "dominant_share": float(shares[main]), "controller_acts_on_it": bool(seen),
            "held_by": passive["stiffness"], "damped_by": passive["damping"], "why": why}


@dataclass(frozen=True)
class CertifiedCar:
    """The coupled car of a controller (physics mode) and the split by its force-free integrators (None where the
    controller does not drive them): what the vehicle stage certifies and simulates."""

    body: object  # maglev_opt.vehicle.VehicleBody
    vehicle: StateSpace
    split: object  # ForceFreeSplit | None

    @property
    def simulated(self) -> StateSpace:
        """The loop the stage certifies and simulates: the full car, or its quotient by the force-free integrators."""
        return self.vehicle if self.split is None else quotient(self.vehicle, self.split)


def certified_car(problem: Problem, model: LoopModel, controller: Controller) -> CertifiedCar:
    """The vehicle stage's car of ``controller`` (physics mode), built as :func:`vehicle_study` builds it."""
    body = vehicle_body(problem, model.plant)
    vehicle = _coupled_car(model, controller.loop_gains, body, controller.measurement, controller.loop_names)
    return CertifiedCar(body, vehicle, _force_free_split(model, controller, body))


def certified_loop(problem: Problem, model: LoopModel, controller: Controller, car: CertifiedCar | None = None) -> np.ndarray:
    """The state matrix of the loop the vehicle stage certifies for ``controller``: the coupled car (physics mode), by
    the force-free integrators' quotient where the controller drives them; worksheet mode's module loop."""
    if problem.mode == "worksheet":
        return model.closed_loop(list(controller.gains[0])).A
    return (car or certified_car(problem, model, controller)).simulated.A


def car_limits(problem: Problem, model: LoopModel, controller: Controller, car: CertifiedCar | None = None) -> list[Limit] | None:
    """The problem's gap and coil limits at every magnet of the car (physics mode), as the vehicle stage reads them on
    the problem's own delay model, without its refinement of the passing step to the exact delay: the same car, the
    same scenarios at the same sample rate, the same passing step. None where the car is unstable (no responses)."""
    if problem.mode == "worksheet":
        return None
    car = car or certified_car(problem, model, controller)
    simulated, body = car.simulated, car.body
    if simulated.spectral_abscissa >= 0:
        return None
    relative = _with_relative_heave(simulated, body.vertical)
    responses = {name: simulate(relative, sc, samples_per_second=500.0)
                 for name, sc in vehicle_scenarios(problem, car.vehicle, body.vertical).items()}
    passing = _passing_step(problem, relative, body.geometry, body.vertical)
    return _module_limits(problem, {**responses, "step_passing": passing}, {})


def _force_free_split(model: LoopModel, controller: Controller, body):
    """The split of the car's states by the force-free integrator combinations, where the controller drives them
    (None where it does not: the full loop is certified, no quotient)."""
    if not controller.drives_force_free(body.geometry.axis_rows):
        return None
    return _split(model, controller.gains, body)


def _split(model: LoopModel, gains, body):
    """:func:`force_free_split` of the car's states; a normal-conducting magnet's marginal modes hold its flux at
    Kf x3 (the current its integrator commands), which the split's integrator direction carries."""
    s = model.structure
    direction = None
    if s.normal_conducting:
        direction = np.zeros(s.n_states - 2)
        direction[0], direction[1] = 1.0, float(np.atleast_2d(gains)[0, 3])  # (x3, flux, ...): x3 and phi = Kf x3
    return force_free_split(_force_rows(body), 2 * len(body.dof_names), s.n_states - 2, direction=direction)


def _coupled_car(model: LoopModel, gains, body, channels, names) -> StateSpace:
    """The coupled car of ``body`` closed by the controller's loops (``channels`` rows, one [Ka, Kv, Ki, Kf] each)."""
    return coupled_vehicle(model.structure, gains, list(model.loop_parameters), body.magnets, body.mass_matrix, body.geometry.axis_rows,
                           body.passive_stiffness, body.passive_damping, body.load_rows, body.dof_names, ("Fz", "Fy"),
                           channels=channels, channel_names=names, passive_rail=body.passive_rail)


def _force_rows(body) -> np.ndarray:
    """J weighted by each magnet's current share: the combinations whose commands push nothing are its left null space
    (the force-free integrators); exactly J for identical magnets."""
    return body.current_shares[:, None] * body.geometry.axis_rows


def _full_certificate(vehicle: StateSpace) -> dict:
    """The decay-rate certificate of the whole coupled loop, through the one policy (exact check, rounding covered)."""
    started = time.perf_counter()
    # Power-of-two balancing is an exact similarity: the coil's ampere-turn scale would otherwise leave P ill-conditioned.
    Ab, _ = balance(vehicle.A)
    cert = certify_loop(Ab)
    return {"certified": cert.certified, "status": cert.status.value, "decay_rate": cert.decay_rate,
            "spectral_abscissa": cert.spectral_abscissa, "time_s": time.perf_counter() - started,
            "scope": f"the full {vehicle.A.shape[0]}-state coupled loop (power-of-two balanced), no quotient",
            "states": int(vehicle.A.shape[0])}


def _passing_step(problem: Problem, system: StateSpace, geo, factor: float):
    """The problem's step irregularity under both rails, met by module i at t_i = (X_front - X_i) / V at the ride speed."""
    speed = problem.section("ride").speed
    station = geo.positions[:, 0]
    arrival = (station.max() - station) / speed
    heights = problem.scenarios.step.height * np.broadcast_to(np.asarray(factor, dtype=float), station.shape)  # along each axis
    return passing_step(system, arrival, heights, problem.scenarios.step.horizon + float(arrival.max()))


#: (Pade order, sections) of the successive refinements of the car's limits toward the exact delay: order 2 converges
#: slowly in sections and breaks down numerically past ~16 of them. The car's passing-step peaks are refined until
#: successive levels agree to DELAY_REFINEMENT (relative).
DELAY_LEVELS = ((4, 2), (6, 2), (6, 3))
DELAY_REFINEMENT = 1e-4


def _exact_delay_limits(problem: Problem, model: LoopModel, gains, channels, names, body, quotiented: bool,
                        pade: list[Limit], motions: dict) -> list[Limit]:
    """The passing step's gap and coil limits converged to the exact delay, as the tuner's check converges its peaks.

    The car is rebuilt with the delay as Pade cascades of rising order and sections (``DELAY_LEVELS``) until every
    passing-step limit changes by at most DELAY_REFINEMENT (relative) from the previous level. Only the passing step
    is refined: its exact piecewise-constant propagation is cheap (under 1 s a level), while the gust and descent
    responses of the refined cars cost tens of seconds each on two cores; those limits keep the problem's Pade cascade
    and say so. Every limit names the delay model its value came from, and so does every scenario's entry of ``motions``
    (the passing step's per-module peaks are replaced by the refined ones).
    """
    for m in motions.values():
        m["delay_model"] = pade_label(model)
    labelled = [replace(c, delay_model=pade_label(model)) for c in pade]
    mine = [i for i, c in enumerate(pade) if c.key.scenario == "step_passing"]
    if model.delay <= 0 or not mine:
        return labelled
    geo, factor = body.geometry, body.vertical
    previous, label, per_module = [pade[i] for i in mine], None, None
    for order, sections in DELAY_LEVELS:
        m = model.with_delay_sections(sections, order)
        car = _coupled_car(m, gains, body, channels, names)
        if quotiented:
            car = quotient(car, _split(m, gains, body))
        scratch: dict = {}
        refined = _module_limits(problem, {"step_passing": _passing_step(problem, _with_relative_heave(car, factor), geo, factor)},
                                 scratch)
        per_module = scratch["step_passing"]["per_module"]
        if [c.key.replace(module=None) for c in refined] != [c.key.replace(module=None) for c in previous]:
            return labelled  # not the same limits (cannot happen for one problem): keep the Pade figures, labelled
        moved = max(abs(a.value - b.value) / max(abs(a.value), 1e-300) for a, b in zip(refined, previous))
        previous = refined
        if moved <= DELAY_REFINEMENT:
            label = f"Pade cascade refined to the exact delay (successive refinements within {DELAY_REFINEMENT:g})"
            break
    label = label or (f"Pade cascade of order {DELAY_LEVELS[-1][0]} in {DELAY_LEVELS[-1][1]} sections (refinements did not "
                      f"converge within {DELAY_REFINEMENT:g})")
    for i, c in zip(mine, previous):
        labelled[i] = replace(c, delay_model=label)
    # The same limits on the problem's own delay model, before the refinement: what the tuner's loop model says of them.
    before = [{"name": pade[i].name, "value": pade[i].value, "unit": pade[i].unit, "module": pade[i].key.module,
               "delay_model": pade_label(model)} for i in mine]
    motions["step_passing"].update(per_module=per_module, delay_model=label, on_the_problems_delay_model=before)
    return labelled


def _plateau_from(response, name: str, t: float, peak: float) -> float | None:
    """The first sample where output ``name`` is within PLATEAU of its ``peak``, where that is well before the peak's
    time ``t`` (the descent's steady error is flat for seconds; rounding picks the instant of its maximum); else None."""
    from ..analysis.check import PLATEAU, PLATEAU_EARLIER

    y = np.abs(np.asarray(response.y[:, response.system.output_names.index(name)]))
    near = np.flatnonzero(y >= peak * (1.0 - PLATEAU))
    first = float(response.t[near[0]]) if near.size else t
    return first if first < (1.0 - PLATEAU_EARLIER) * t else None


#: The car's output (``<stem>_<module>``, vehicle.coupled_vehicle) that carries each magnet limit's kind.
CAR_OUTPUT = {"coil_current": "coil", "current_swing": "coil", "voltage": "voltage", "flux_density": "flux_density",
              "current_rate": "current_rate"}


def _module_limits(problem: Problem, responses: dict, motions: dict, unread_limits: dict | None = None) -> list[Limit]:
    """The problem's gap and coil limits at every module, in every vehicle scenario (worst module; exact, no tolerance).

    The gap bounds of [constraints] (gust_gap, descent_gap, step_gap for the passing step) and the coil limit
    (limits.coil_ampere_turns when constraints.coil_limit_scenarios = "all"); the lateral gust carries the coil limit only.
    Per-module peaks go into ``motions[scenario]["per_module"]``.
    """
    lim = problem.section("constraints")
    gap_bound = {"gust": lim.gust_gap, "descent": lim.descent_gap, "step_passing": lim.step_gap}
    # The magnet's own limits (analysis.limits.magnet_limits, the module loop's) read on the car's outputs that carry them.
    magnet = [(CAR_OUTPUT[kind], kind, bound, unit) for kind, bound, unit in magnet_limits(problem) if kind in CAR_OUTPUT]
    out = []
    for name, response in responses.items():
        modules = range(1, magnet_count(response.system) + 1)
        # An output that sees the force-free integrators is not on the quotient the stage simulates (a normal-conducting
        # magnet's current follows its integrator's command): its limit cannot be read there, which is a failure.
        unread = sorted({kind for what, kind, bound, _ in magnet if bound > 0 and f"{what}_1" not in response.system.output_names})
        if unread and unread_limits is not None:
            unread_limits[name] = unread
        stems = ("gap_error",) + tuple(what for what, *_ in magnet if f"{what}_1" in response.system.output_names)
        found = response.peaks([f"{what}_{i}" for what in stems for i in modules])
        per = {what: [found[f"{what}_{i}"] for i in modules] for what in stems}
        motions.setdefault(name, {})["per_module"] = {
            k: [{"time": float(t), "peak": abs(float(v))} for t, v in vals] for k, vals in per.items()}
        for what, kind, bound, unit in (("gap_error", "gap_error", gap_bound.get(name, 0.0), "m"), *magnet):
            if bound <= 0 or what not in per:
                continue
            sizes = [abs(v) for _, v in per[what]]
            worst = first_of_extreme(sizes)  # the first of mirror-image modules that tie to rounding
            t, v = per[what][worst][0], max(sizes)
            limit = Limit.check(LimitKey(kind, name, module=worst + 1), abs(v), bound, "upper", unit, time=t, active=False)
            out.append(replace(limit, plateau_from=_plateau_from(response, f"{what}_{worst + 1}", t, abs(v))))
    return out


def _dc_gain(system: StateSpace, inputs: list[str]) -> np.ndarray:
    """Steady outputs for a unit step on the summed ``inputs`` of a Hurwitz system."""
    columns = [system.input_names.index(n) for n in inputs]
    b, d = system.B[:, columns].sum(axis=1), system.D[:, columns].sum(axis=1)
    return system.C @ np.linalg.solve(-system.A, b) + d
