"""The vehicle job: 12 modules in the worksheet's form or as a coupled rigid body, the nonlinear check, ride quality, certificate."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..analysis.responses import Scenario, simulate, worksheet_scenarios
from ..design.analytic import closed_form_design
from ..model.closed_loop import StateSpace
from ..model.loop_model import LoopModel, loop_model
from ..problem import Problem
from ._coupled import coupled_vehicle
from ._geometry import DOF_NAMES, N_MODULES, canted_geometry, roll_spring, worksheet_layout
from ._nonlinear import NONLINEAR_UNITS, simulate_nonlinear_module
from ._ride import RIDE_UNITS, ride_model, ride_quality
from ._worksheet import worksheet_vehicle

MOTION_UNITS = {"y": "m", "z": "m", "theta": "rad", "psi": "rad", "phi": "rad", "time": "s"}


def _peaks(response, names) -> dict:
    out = {}
    for name in names:
        t, v = response.peak(name)
        out[name] = {"peak": abs(v), "peak_signed": v, "time": t, "final": float(response.exact(response.scenario.horizon)[response.system.output_names.index(name)])}
    return out


def _module_inputs(system: StateSpace, gust: float, g: float, lateral: float = 0.0) -> tuple[float, ...]:
    values = []
    for name in system.input_names:
        values.append({"Fd": gust, "Fz": gust, "Fy": lateral}.get(name, g))
    return tuple(values)


def vehicle_scenarios(problem: Problem, system: StateSpace, guideway_factor: float) -> dict[str, Scenario]:
    """Gust on every module (worksheet) or on the body (physics), the descent on every module, the lateral gust."""
    sc, veh = problem.scenarios, problem.section("vehicle")
    horizon = veh.horizon
    gust = _module_inputs(system, sc.gust.force, 0.0)
    out = {"gust": Scenario("gust", (0.0, horizon), (gust, gust), "vertical gust, Fig. 8")}
    slope = -sc.descent.drop / sc.descent.duration * guideway_factor
    t_end = min(sc.descent.duration, sc.descent.horizon)
    out["descent"] = Scenario("descent", (0.0, t_end), (_module_inputs(system, 0.0, 0.0), _module_inputs(system, 0.0, slope * t_end)),
                              "guideway descending under every module, Fig. 9")
    if "Fy" in system.input_names:
        lat = _module_inputs(system, 0.0, 0.0, veh.lateral_gust)
        out["lateral_gust"] = Scenario("lateral_gust", (0.0, horizon), (lat, lat), "lateral gust ahead of the centre of mass")
    return out


@dataclass(frozen=True)
class VehicleStudy:
    problem: Problem
    model: LoopModel
    gains: list
    design: str
    vehicle: StateSpace
    form: str  # "worksheet" (eq. 29-32) or "coupled rigid body"
    coefficients: np.ndarray | None
    cross_terms: np.ndarray | None
    responses: dict = field(repr=False)
    motions: dict = field(default_factory=dict)
    lift: dict = field(default_factory=dict)
    certificate: dict = field(default_factory=dict)
    nonlinear: dict = field(default_factory=dict)
    ride: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        units = {"gains": {"Ka": "s^2", "Kv": "s", "Ki": "1/s", "Kf": "A/m"}, "motions": MOTION_UNITS, "nonlinear": NONLINEAR_UNITS,
                 "ride": RIDE_UNITS, "coefficients": "kg (heave, sway) and kg*m (pitch, yaw)", "cross_terms": "N*m/rad",
                 "lift": {"heave_per_gap": "m/m", "sway_per_gap": "m/m"}, "poles": "rad/s"}
        poles = sorted(self.vehicle.poles, key=lambda p: (p.real, p.imag))
        return {
            "status": "evaluated", "problem": self.problem.name, "source": self.problem.source, "mode": self.problem.mode,
            "form": self.form, "design": self.design, "units": units,
            "gains": dict(zip(("Ka", "Kv", "Ki", "Kf"), self.gains)),
            "states": len(self.vehicle.state_names),
            "poles": [{"re": float(p.real), "im": float(p.imag)} for p in poles],
            "spectral_abscissa": self.vehicle.spectral_abscissa,
            "coefficients": None if self.coefficients is None else self.coefficients.tolist(),
            "cross_terms": None if self.cross_terms is None else self.cross_terms.tolist(),
            "motions": self.motions, "lift": self.lift, "certificate": self.certificate,
            "nonlinear": self.nonlinear, "ride": self.ride,
            "corrections": list(self.model.corrections), "notes": list(self.model.notes),
        }

    def write_figures(self, out_dir: Path) -> list[str]:
        from . import _figures

        return _figures.write_all(self, out_dir)


def _certificate(A: np.ndarray, internal: np.ndarray | None) -> dict:
    """The decay-rate certificate of the loop (on the quotient by the force-free integrator modes, when there are any)."""
    try:
        from ..certify import certify_decay_rate
    except ImportError as exc:  # the certificate machinery is optional at run time
        return {"status": "unavailable", "certified": False, "reason": f"maglev_opt.certify not importable ({exc})"}
    info: dict = {}
    if internal is not None and internal.shape[1]:
        residual = float(np.linalg.norm(A @ internal) / max(np.linalg.norm(A), 1.0))
        # Orthonormal complement: the induced map on R^n / span(internal) is P A P^T (A maps the span to 0).
        Q, _ = np.linalg.qr(internal, mode="complete")
        P = Q[:, internal.shape[1]:].T
        info = {"internal_integrator_modes": int(internal.shape[1]), "internal_mode_residual": residual,
                "scope": "quotient by the integrator combinations that exert no force on the body (eigenvalue 0: marginal, not certified)"}
        A = P @ A @ P.T
    result = certify_decay_rate(A).to_dict()
    result.update(info)
    return result


def vehicle_study(problem: Problem, *, gains=None, design: str = "analytic", monte_carlo: bool = True,
                  nonlinear_scenarios: tuple[str, ...] = ("gust", "descent", "step", "combined")) -> VehicleStudy:
    """Evaluate a design (default: the closed form for the problem's spec) on the 12-module vehicle.

    Parameters
    ----------
    gains
        [Ka, Kv, Ki, Kf] (SI); ``None`` for the closed form.
    design
        Label of where the gains came from (``analytic`` or ``tuned``).
    """
    model = loop_model(problem)
    p = model.plant
    if gains is None:
        gains = closed_form_design(p.mass, p.stiffness, p.current_gain, problem.spec.damping, problem.spec.bandwidth).gains.vector
    gains = [float(g) for g in gains]
    veh = problem.section("vehicle")
    layout = worksheet_layout(veh.front_arm, veh.middle_arm, veh.inner_arm)
    mass = veh.mass or p.mass
    coefficients = cross = None
    lift: dict = {}
    if problem.mode == "worksheet":
        body = [mass, veh.pitch_inertia, veh.yaw_inertia, veh.cant_angle, veh.worksheet_pitch_cant_angle, veh.worksheet_rail_stiffness]
        vehicle, coefficients, cross = worksheet_vehicle(model.structure, gains, p.parameters, list(model.loop_parameters), body, layout)
        form, factor, motion_names, internal = "worksheet (eq. 29-32)", 1.0, ("y", "z", "theta", "psi"), None
    else:
        geo = canted_geometry(layout, veh.cant_angle, veh.half_width)
        # The problem's plant is the car's loop; each module carries 1/n of it (the closed-form gains are unchanged).
        gravity = problem.plant.gravity
        share_force = mass * gravity / (N_MODULES * math.cos(veh.cant_angle))
        k_perp = roll_spring(share_force, p.gap or 0.0254 * 2, veh.pole_offset) if p.gap else 0.0
        radius2 = float(np.sum(geo.perpendicular_rows[:, 2] ** 2))
        k_roll = k_perp * radius2
        c_perp = 2 * veh.roll_damping * k_perp / math.sqrt(k_roll / veh.roll_inertia) if k_roll > 0 else 0.0
        mass_matrix = np.diag([mass, mass, veh.roll_inertia, veh.pitch_inertia, veh.yaw_inertia])
        loads = np.zeros((5, 2))
        loads[0, 0] = 1.0
        loads[1, 1] = 1.0
        loads[4, 1] = veh.lateral_gust_arm  # yaw moment of a lateral force ahead of the centre of mass
        magnet = [p.stiffness / N_MODULES, p.current_gain / N_MODULES, k_perp, c_perp]
        vehicle = coupled_vehicle(model.structure, gains, list(model.loop_parameters), magnet, mass_matrix,
                                  geo.axis_rows, geo.perpendicular_rows, loads, DOF_NAMES, ("Fz", "Fy"))
        form, factor, motion_names = "coupled rigid body", math.cos(veh.cant_angle), ("z", "y", "phi", "theta", "psi")
        # Integrator combinations whose forces cancel on the body: null space of J^T in the x3 coordinates.
        _, sv, Vt = np.linalg.svd(geo.axis_rows.T)
        null = Vt[int(np.sum(sv > 1e-9 * sv[0])):].T
        internal = np.zeros((vehicle.A.shape[0], null.shape[1]))
        n_c = model.structure.n_states - 2
        x3_rows = [10 + i * n_c for i in range(N_MODULES)]
        internal[x3_rows, :] = null
        # Left and right gaps in unison: steady heave and sway per unit gap shift (integral action makes it exact).
        g_cols = [vehicle.input_names.index(f"g{i + 1}") for i in range(N_MODULES)]
        dc = _dc_gain(vehicle, internal, g_cols)
        lift = {"heave_per_gap": float(dc[vehicle.output_names.index("z")]), "sway_per_gap": float(dc[vehicle.output_names.index("y")]),
                "expected_heave_per_gap": 1.0 / math.cos(veh.cant_angle)}
    scenarios = vehicle_scenarios(problem, vehicle, factor)
    responses, motions = {}, {}
    if vehicle.spectral_abscissa <= 1e-9:
        for name, sc in scenarios.items():
            responses[name] = simulate(vehicle, sc, samples_per_second=500.0)
            motions[name] = _peaks(responses[name], motion_names)
    certificate = _certificate(vehicle.A, internal)
    nonlinear = {}
    if p.has_nonlinear_model:
        module_scenarios = worksheet_scenarios(problem)
        for name in nonlinear_scenarios:
            try:
                r = simulate_nonlinear_module(model.structure, gains, p, list(model.loop_parameters), module_scenarios[name],
                                              problem.limits.coil_ampere_turns)
            except RuntimeError as exc:  # the solver gave up: a failed scenario, recorded, and the study goes on
                nonlinear[name] = {"passed": False, "failure": str(exc), "crashed": False, "saturated": None,
                                   "min_gap": None, "peak_coil_current": None}
                continue
            nonlinear[name] = r.to_dict()
    ride_spec = problem.section("ride")
    outputs = {"rms_gap_error": "gap_error", "rms_coil_current": "coil_ampere_turns"}
    module_ride = ride_model(model.closed_loop(gains), {"g": 1.0}, outputs, "acceleration", ride_spec.speed, ride_spec.roughness, ride_spec.cutoff)
    ride = {"module": ride_quality(module_ride, ride_spec, monte_carlo=monte_carlo).to_dict()}
    if problem.mode != "worksheet":
        v_ride = ride_model(vehicle, {f"g{i + 1}": factor for i in range(N_MODULES)},
                            {"rms_gap_error": "gap_error_1", "rms_coil_current": "coil_1"}, "ddz",
                            ride_spec.speed, ride_spec.roughness, ride_spec.cutoff)
        ride["vehicle_heave_in_unison"] = ride_quality(v_ride, ride_spec, monte_carlo=False).to_dict()
    return VehicleStudy(problem, model, gains, design, vehicle, form, coefficients, cross, responses, motions, lift,
                        certificate, nonlinear, ride)


def _dc_gain(system: StateSpace, internal: np.ndarray, columns: list[int]) -> np.ndarray:
    """Steady output for a unit step on the summed ``columns``, on the quotient by the force-free integrator modes."""
    Q, _ = np.linalg.qr(internal, mode="complete")
    P = Q[:, internal.shape[1]:].T
    A, b = P @ system.A @ P.T, P @ system.B[:, columns].sum(axis=1)
    C, d = system.C @ P.T, system.D[:, columns].sum(axis=1)
    return C @ np.linalg.solve(-A, b) + d
