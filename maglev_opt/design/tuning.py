"""The tuning NLP (CasADi + IPOPT): gains against gap, force and robustness limits over several plant models.

Formulation (see shared numerics notes for the measurements behind each choice):
- decision variables are log-scaled gains relative to the closed form at the
  current plant, so every variable is O(1) whatever the mass and gap;
- time responses use an exact first-order-hold step (an SX Taylor expm in
  balanced coordinates), not RK4, and peak rows are imposed on every
  ``peak_stride``-th sample; the check after the solve uses exact matrix
  exponentials over the full horizon and, if a sample in between violates a
  limit, that sample is added and the NLP rebuilt and re-solved;
- |S(jw)| rows use characteristic polynomials, |S|^2 = |Dol|^2 / ((1+D)^2 |Dcl|^2),
  so no complex arithmetic enters the NLP; phase and delay margins are rows
  |1 + L| >= 2 sin(margin/2) switched on near the gain crossovers by their bounds;
- stability (and the decay rate) is the Routh test on the shifted polynomial.
Everything a sweep changes (mass, stiffness, current gain, loop dynamics and
the reference gains) is a parameter: the solver is built once and warm-started.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import Enum

import casadi as ca
import numpy as np

from ..analysis.evaluate import evaluate_design
from ..analysis.responses import worksheet_scenarios
from ..analysis.robustness import robustness
from ..errors import DesignFailure
from ..model.closed_loop import LoopStructure, closed_loop_function, loop_gain_function
from ..model.discretize import balancing_scaling, foh_matrices, squarings_for
from ..model.loop_model import loop_model
from ..model.magnet import OperatingPoint
from .analytic import Gains, closed_form_design
from .polynomials import characteristic_coefficients, polynomial_at_jw, routh_first_column

SCENARIO_ORDER = ("gust", "descent", "step")  # simulated; "combined" is their sum on the same grid


class TuneStatus(str, Enum):
    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    FAILED = "failed"
    ITERATION_LIMIT = "iteration_limit"
    NOT_VERIFIED = "not_verified"  # IPOPT converged but the independent check found a violated limit


@dataclass(frozen=True)
class TuneResult:
    status: TuneStatus
    gains: Gains | None
    objective: float | None
    constraints: list
    robustness: dict
    solver: dict
    analytic: dict
    models: list
    warm_start: dict | None = field(default=None, repr=False)
    messages: tuple = ()

    @property
    def ok(self) -> bool:
        return self.status is TuneStatus.OPTIMAL

    @property
    def violated(self) -> list:
        return [c for c in self.constraints if not c["satisfied"]]

    def to_dict(self) -> dict:
        return {
            "status": self.status.value,
            "objective": self.objective,
            "gains": self.gains.to_dict() if self.gains else None,
            "constraints": self.constraints,
            "robustness": self.robustness,
            "analytic": self.analytic,
            "solver": self.solver,
            "models": self.models,
            "messages": list(self.messages),
        }


def _plant_models(nominal: OperatingPoint, uncertainty) -> list[tuple[float, float, float]]:
    """Factors (mass, Kz, KIc) of the model set: the nominal plant and the corners of the box."""
    masses = sorted({uncertainty.mass_min, uncertainty.mass_max, 1.0})
    masses = [masses[0], masses[-1]] if len(masses) > 1 else masses
    kz = [1.0 - uncertainty.stiffness, 1.0 + uncertainty.stiffness] if uncertainty.stiffness else [1.0]
    ki = [1.0 - uncertainty.current_gain, 1.0 + uncertainty.current_gain] if uncertainty.current_gain else [1.0]
    corners = [(a, b, c) for a in masses for b in kz for c in ki]
    return [(1.0, 1.0, 1.0)] + [c for c in corners if c != (1.0, 1.0, 1.0)]


class Tuner:
    """Builds the NLP once for a problem's loop structure, model set, scenarios and limits; solves it many times."""

    def __init__(self, problem, *, closed_form: bool | None = None):
        self.problem = problem
        self.spec = problem.section("tune")
        self.limits = problem.section("constraints")
        self.closed_form = self.spec.closed_form if closed_form is None else closed_form
        # The closed form assumes the ideal loop; closed-form mode poses and checks the spec there.
        self.model = loop_model(problem).ideal if self.closed_form else loop_model(problem)
        self.scenarios = worksheet_scenarios(problem)
        # Every model is checked after each solve; the NLP carries only the nominal model
        # and those that were found violating (an active set over models keeps the NLP small).
        self.all_factors = [(1.0, 1.0, 1.0)] if self.closed_form else _plant_models(self.model.plant, problem.section("uncertainty"))
        self.factors = [self.all_factors[0]]
        self.extra_samples: set[int] = set()
        t0 = time.perf_counter()
        self._build()
        self.build_time_s = time.perf_counter() - t0

    # ------------------------------------------------------------------ building
    def _reference(self, plant: OperatingPoint) -> Gains:
        return closed_form_design(plant.mass, plant.stiffness, plant.current_gain, self.problem.spec.damping,
                                  self.problem.spec.bandwidth).gains

    def _build(self) -> None:
        independent = self.spec.parametrization == "independent" and not self.closed_form
        n_gain_vars = 4 if independent else 3
        z = ca.SX.sym("z", n_gain_vars)
        p = ca.SX.sym("p", 10)  # m, Kz, KIc, tau, w_sensor, delay, ref Ka, ref Kv, ref Ki, ref Kf
        m, kz, kic = p[0], p[1], p[2]
        loop = p[3:6]
        ref_ka, ref_kv, ref_ki, ref_kf = p[6], p[7], p[8], p[9]
        if independent:
            Ka, Kv, Ki, Kf = ref_ka * ca.exp(z[0]), ref_kv * ca.exp(z[1]), ref_ki * ca.exp(z[2]), ref_kf * ca.exp(z[3])
        else:
            wz = 2.0 / ref_kv * ca.exp(z[0])
            Ka, Kv, Ki, Kf = 1.0 / wz**2, 2.0 / wz, ref_ki * ca.exp(z[1]), ref_kf * ca.exp(z[2])
        gains = ca.vertcat(Ka, Kv, Ki, Kf)
        self._gains_fn = ca.Function("gains", [z, p], [gains], ["z", "p"], ["gains"])
        extra = []  # auxiliary variables: epigraph t, decay rate alpha, or bandwidth wCL
        rows, lbg, ubg, self._groups = [], [], [], {}

        def add(name, expr, lo, hi, scale=1.0):
            start = sum(r.numel() for r in rows)
            rows.append(expr)
            k = expr.numel()
            lbg.extend(np.broadcast_to(lo, (k,)).tolist())
            ubg.extend(np.broadcast_to(hi, (k,)).tolist())
            self._groups.setdefault(name, []).append((start, start + k, scale))

        nominal_ref = self._reference(self.model.plant)
        if self.closed_form:
            w_cl = ca.SX.sym("w_cl")
            extra.append(w_cl)
            ideal = LoopStructure(stiffness_on_gap=self.model.structure.stiffness_on_gap,
                                  disturbance_over_D=self.model.structure.disturbance_over_D)
            A = closed_loop_function(ideal)(gains, ca.vertcat(m, kz, kic), ca.DM.zeros(3))[0]
            zeta = self.problem.spec.damping
            wol = ca.sqrt(kz / m)
            scale = self.problem.spec.bandwidth
            got = characteristic_coefficients(A, scale)
            want = [1, (wol + 2 * zeta * w_cl) / scale, (w_cl**2 + 2 * zeta * w_cl * wol) / scale**2, wol * w_cl**2 / scale**3]
            add("characteristic polynomial", ca.vertcat(*[got[k] - want[k] for k in (1, 2, 3)]), 0.0, 0.0)
            # The target's factor (s + wOL) is the cancellation; Routh rows keep the solve on the stable
            # root (the equations also admit non-physical roots).
            add("stability (Routh)", ca.vertcat(*routh_first_column(got)), 1e-10, np.inf)
            objective = ca.SX(0)  # a feasibility problem: the spec's equations fix the gains
            x = ca.vertcat(z, w_cl)
            self._bandwidth_index = n_gain_vars
        else:
            x, objective = self._build_tuning(z, p, gains, loop, nominal_ref, extra, add)
        self._x = x
        self._n_gain_vars = n_gain_vars
        g = ca.vertcat(*rows)
        self._g_fn = ca.Function("g", [x, p], [g])
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        nlp = {"x": x, "p": p, "f": objective, "g": g}
        base = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.max_iter": self.spec.max_iterations, "ipopt.mu_strategy": "adaptive",
                "ipopt.tol": 1e-12 if self.closed_form else 1e-8, "ipopt.acceptable_tol": 1e-10 if self.closed_form else 1e-6}
        if not self.closed_form and self.spec.hessian == "limited-memory":
            # The exact Hessian of the unrolled responses dominated build and solve time (measured: 100 s
            # build, 65 s solve for 9 models); a quasi-Newton Hessian keeps both to seconds.
            base["ipopt.hessian_approximation"] = "limited-memory"
        self._solver_cold = ca.nlpsol("tune_cold", "ipopt", nlp, base)
        warm = dict(base)
        warm.update({"ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-6,
                     "ipopt.warm_start_slack_bound_push": 1e-6, "ipopt.warm_start_mult_bound_push": 1e-6,
                     "ipopt.mu_init": 1e-4})
        self._solver_warm = ca.nlpsol("tune_warm", "ipopt", nlp, warm)
        n = x.numel()
        self._lbx = np.full(n, -3.0)
        self._ubx = np.full(n, 3.0)
        if self.closed_form:
            self._lbx[-1] = self._ubx[-1] = self.problem.spec.bandwidth  # the spec fixes the bandwidth
            self._lbx[:-1], self._ubx[:-1] = -3.0, 3.0

    def _build_tuning(self, z, p, gains, loop, nominal_ref, extra, add):
        spec, lim = self.spec, self.limits
        structure = self.model.structure
        dt = spec.time_step
        window = min(spec.window, max(s.horizon for s in self.scenarios.values()))
        n_steps = int(round(window / dt))
        stride = spec.peak_stride
        samples = sorted(set(range(1, n_steps + 1, stride)) | {k for k in self.extra_samples if k <= n_steps})
        self._samples, self._dt, self._n_steps = samples, dt, n_steps
        t_epi = ca.SX.sym("t")
        alpha = ca.SX.sym("alpha")
        objective_name = spec.objective
        x_parts = [z]
        if objective_name.startswith("peak"):
            x_parts.append(t_epi)
        if objective_name == "max_decay_rate":
            x_parts.append(alpha)
        x = ca.vertcat(*x_parts)
        coil_limit = self.problem.limits.coil_ampere_turns if lim.coil_limit_scenarios == "all" else 0.0
        gap_bounds = {"gust": lim.gust_gap, "descent": lim.descent_gap, "step": lim.step_gap, "combined": lim.combined_gap}
        # Reference magnitudes (closed form, nominal plant) so every row is O(1).
        ref_sys = self.model.closed_loop(nominal_ref.vector)
        scaling = balancing_scaling(ref_sys.A)
        norm = np.linalg.norm(ref_sys.A * np.outer(1 / scaling, scaling), 1) * dt
        squarings = squarings_for(norm * 4.0)  # head-room: trial gains may be faster than the reference
        inputs = np.stack([np.array([self.scenarios[s].input_at(k * dt) for k in range(n_steps + 1)]) for s in SCENARIO_ORDER], axis=2)
        ise_terms = []
        peak_rows = []
        omega = np.logspace(0, math.log10(3e4), spec.frequencies)
        self._omega = omega
        freq_scale = self.problem.spec.bandwidth
        for i, (fm, fk, fi) in enumerate(self.factors):
            plant_i = ca.vertcat(p[0] * fm, p[1] * fk, p[2] * fi)
            A, B, C, D = closed_loop_function(structure)(gains, plant_i, loop)
            t = ca.DM(scaling)
            A_b = A * ca.mtimes(ca.DM(1 / scaling), ca.transpose(t))
            B_b = B * ca.repmat(ca.DM(1 / scaling), 1, 2)
            C_b = C[0:2, :] * ca.repmat(ca.transpose(t), 2, 1)
            D_b = D[0:2, :]
            Phi, Gu, Gs = foh_matrices(A_b, B_b, dt, squarings)
            X = ca.SX.zeros(A.shape[0], len(SCENARIO_ORDER))
            outputs = {}
            for k in range(n_steps + 1):
                Uk = ca.DM(inputs[k])
                if k in samples or k == 0:
                    Y = ca.mtimes(C_b, X) + ca.mtimes(D_b, Uk)  # rows gap, coil; columns scenarios
                    outputs[k] = Y
                if k < n_steps:
                    slope = ca.DM((inputs[k + 1] - inputs[k]) / dt)
                    X = ca.mtimes(Phi, X) + ca.mtimes(Gu, Uk) + ca.mtimes(Gs, slope)
            for k, Y in outputs.items():
                if k == 0:
                    continue
                cols = {s: Y[:, j] for j, s in enumerate(SCENARIO_ORDER)}
                cols["combined"] = Y[:, 0] + Y[:, 1] + Y[:, 2]
                for s, y in cols.items():
                    if coil_limit > 0:
                        add(f"peak coil current, {s}", y[1] / coil_limit, -1.0, 1.0, coil_limit)
                    if gap_bounds[s] > 0:
                        add(f"peak gap error, {s}", y[0] / gap_bounds[s], -1.0, 1.0, gap_bounds[s])
                if objective_name == "peak_gap_gust":
                    peak_rows.append(cols["gust"][0])
                elif objective_name == "peak_coil_combined":
                    peak_rows.append(cols["combined"][1])
                if objective_name == "ise_gust" and i == 0:
                    ise_terms.append(cols["gust"][0])
            # Robustness rows on the frequency grid (the loop broken at the magnet's ampere-turns).
            AL, _, _, DL = loop_gain_function(structure)(gains, plant_i, loop)
            d_loop = -DL[0, 2]
            cl_coeffs = characteristic_coefficients(A_b, freq_scale)
            ol_coeffs = characteristic_coefficients(AL, freq_scale)
            s2, margin_rows, margin_need = [], [], []
            for w in omega:
                re_c, im_c = polynomial_at_jw(cl_coeffs, w / freq_scale)
                re_o, im_o = polynomial_at_jw(ol_coeffs, w / freq_scale)
                den_o = re_o**2 + im_o**2
                # 1 + L = (1 + D) Dcl / Dol, as real and imaginary parts.
                q_re = (1 + d_loop) * (re_c * re_o + im_c * im_o) / den_o
                q_im = (1 + d_loop) * (im_c * re_o - re_c * im_o) / den_o
                one_plus_l_sq = q_re**2 + q_im**2
                s2.append(1.0 / one_plus_l_sq)
                need = 0.0
                if lim.phase_margin > 0:
                    need = max(need, 2 * math.sin(lim.phase_margin / 2))
                if lim.delay_margin > 0:
                    need = max(need, 2 * math.sin(min(math.pi, lim.delay_margin * w) / 2))
                if need > 0:
                    # At a gain crossover (|L| = 1), |1 + L| = 2 sin(PM/2): requiring |1 + L| >= 2 sin(margin/2)
                    # there is exact. The (|L|^2 - 1)^2 term switches the row off away from crossovers,
                    # smoothly, so the rows need not follow the crossovers as the gains move.
                    l_sq = (q_re - 1) ** 2 + q_im**2
                    margin_rows.append(one_plus_l_sq + 4.0 * (l_sq - 1.0) ** 2)
                    margin_need.append(need**2)
            if lim.max_sensitivity > 0:
                add(f"sensitivity rows, model {i}", ca.vertcat(*s2) / lim.max_sensitivity**2, -np.inf, 1.0)
            if margin_rows:
                add(f"margin rows, model {i}", ca.vertcat(*margin_rows) / ca.DM(margin_need), 1.0, np.inf)
            shift = alpha if objective_name == "max_decay_rate" else lim.decay_rate_min
            shifted = characteristic_coefficients(A_b + shift * ca.SX.eye(A.shape[0]), freq_scale)
            add(f"stability (Routh), model {i}", ca.vertcat(*routh_first_column(shifted)), 1e-10, np.inf)
        # Reference magnitude of the objective: its value at the closed form.
        if objective_name.startswith("peak"):
            probe = ca.Function("probe", [z, p], [ca.vertcat(*peak_rows)])
            ref = float(np.max(np.abs(np.array(probe(np.zeros(z.numel()), self._parameters(self.model.plant, nominal_ref))))))
            ref = max(ref, 1e-12)  # guard the scaling against a zero peak
            e = ca.vertcat(*peak_rows) / ref
            add("objective epigraph", ca.vertcat(e - t_epi, -e - t_epi), -np.inf, 0.0)
            self._objective_scale = ref
            objective = t_epi
        elif objective_name == "ise_gust":
            e = ca.vertcat(*ise_terms)
            probe = ca.Function("probe", [z, p], [ca.sumsqr(e)])
            ref = float(probe(np.zeros(z.numel()), self._parameters(self.model.plant, nominal_ref)))
            self._objective_scale = ref * dt * stride
            objective = ca.sumsqr(e) / ref
        else:
            self._objective_scale = 1.0
            objective = -alpha / freq_scale
        return x, objective

    # ------------------------------------------------------------------ solving
    def _parameters(self, plant: OperatingPoint, ref: Gains) -> list[float]:
        return [plant.mass, plant.stiffness, plant.current_gain, *self.model.loop_parameters, *ref.vector]

    def solve(self, plant: OperatingPoint | None = None, *, warm_start: dict | None = None) -> TuneResult:
        """Solve at ``plant`` (default: the problem's), verify independently, and report."""
        plant = plant or self.model.plant
        try:
            ref = self._reference(plant)
        except DesignFailure as exc:
            return self._failure(TuneStatus.FAILED, f"no closed-form reference: {exc}", plant)
        params = self._parameters(plant, ref)
        messages = []
        result = None
        starts = self._starts(warm_start)
        for attempt, (x0, duals) in enumerate(starts):
            for rounds in range(4):
                lbg, ubg = self._lbg, self._ubg
                x0 = self._feasible_epigraph(x0, params)
                solver = self._solver_warm if duals is not None else self._solver_cold
                kwargs = dict(x0=x0, p=params, lbx=self._lbx, ubx=self._ubx, lbg=lbg, ubg=ubg)
                if duals is not None and len(duals["lam_g"]) != len(lbg):
                    duals = None  # the NLP was rebuilt with more rows: the old multipliers do not fit
                    solver = self._solver_cold
                if duals is not None:
                    kwargs.update(lam_x0=duals["lam_x"], lam_g0=duals["lam_g"])
                t0 = time.perf_counter()
                sol = solver(**kwargs)
                elapsed = time.perf_counter() - t0
                stats = solver.stats()
                status = stats["return_status"]
                x_opt = np.array(sol["x"]).ravel()
                gains = np.array(self._gains_fn(x_opt[: self._n_gain_vars], params)).ravel()
                solver_info = {"iterations": int(stats.get("iter_count", -1)), "return_status": status,
                               "solve_time_s": elapsed, "build_time_s": self.build_time_s, "start": attempt, "round": rounds}
                candidate = self._verify(gains, plant, ref, x_opt, params, sol, solver_info, messages)
                result = self._better(result, candidate)
                if candidate.status is not TuneStatus.NOT_VERIFIED:
                    break
                # The check found a violation the NLP's rows missed (a model or a sample between
                # samples); they were added and the NLP rebuilt: re-solve from this point.
                x0, duals = x_opt, None
        return result

    def _starts(self, warm_start):
        n = self._x.numel()
        if warm_start is not None:
            return [(np.asarray(warm_start["x"], dtype=float), warm_start)]
        if self.closed_form:
            # Deliberately not the answer: the closed-form check must find the closed form, not start on it.
            x0 = np.zeros(n)
            x0[: self._n_gain_vars] = [0.25, -0.2, 0.3][: self._n_gain_vars]
            x0[-1] = self.problem.spec.bandwidth
            return [(x0, None)]
        rng = np.random.default_rng(7)
        starts = [(np.zeros(n), None)]
        for _ in range(self.spec.starts - 1):
            x0 = np.zeros(n)
            x0[: self._n_gain_vars] = rng.uniform(-0.5, 0.5, self._n_gain_vars)
            starts.append((x0, None))
        return starts

    def _feasible_epigraph(self, x0, params):
        """Start the epigraph variable at the current peak so IPOPT starts on its feasible side."""
        x0 = np.array(x0, dtype=float)
        if not self.closed_form and self.spec.objective.startswith("peak"):
            g = np.array(self._g_fn(np.concatenate([x0[:-1], [0.0]]), params)).ravel()
            (start, stop, _), = self._groups["objective epigraph"]
            x0[-1] = max(1e-3, float(np.max(g[start:stop])) * 1.01)
        return x0

    def _better(self, a: TuneResult | None, b: TuneResult) -> TuneResult:
        if a is None:
            return b
        if b.ok and (not a.ok or (b.objective is not None and a.objective is not None and b.objective < a.objective)):
            return b
        return a

    def _failure(self, status, message, plant) -> TuneResult:
        return TuneResult(status, None, None, [], {}, {"return_status": message}, {}, [], None, (message,))

    def _verify(self, gains_vector, plant, ref, x_opt, params, sol, solver_info, messages) -> TuneResult:
        """Independent re-evaluation at every model; decides the status."""
        status_text = solver_info["return_status"]
        gains = Gains(*map(float, gains_vector))
        analytic = ref.to_dict(math.sqrt(plant.stiffness / plant.mass))
        warm = {"x": x_opt.tolist(), "lam_x": np.array(sol["lam_x"]).ravel().tolist(), "lam_g": np.array(sol["lam_g"]).ravel().tolist()}
        g_values = np.array(self._g_fn(x_opt, params)).ravel()
        constraints, robust_worst, models = self._evaluate_constraints(gains, plant, g_values)
        violated = [c for c in constraints if not c["satisfied"]]
        if status_text in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            status = TuneStatus.OPTIMAL if not violated else TuneStatus.NOT_VERIFIED
            if violated:
                self._add_violating_samples_and_models(violated)
        elif status_text in ("Infeasible_Problem_Detected", "Restoration_Failed", "Converged_To_Local_Infeasibility"):
            status = TuneStatus.INFEASIBLE
        elif status_text == "Maximum_Iterations_Exceeded":
            status = TuneStatus.ITERATION_LIMIT
        else:
            status = TuneStatus.FAILED
        objective = float(sol["f"]) * self._objective_scale if not self.closed_form else 0.0
        if not self.closed_form and self.spec.objective == "max_decay_rate":
            objective = float(x_opt[-1])
        return TuneResult(status, gains, objective, constraints, robust_worst, solver_info, analytic, models, warm, tuple(messages))

    def _add_violating_samples_and_models(self, violated):
        """Add what the NLP missed (a model of the set, or a peak between samples) and rebuild."""
        added = False
        for c in violated:
            factors = self.all_factors[c["model"]]
            if factors not in self.factors:
                self.factors.append(factors)
                added = True
                continue
            t = c.get("time")
            if t is not None and not self.closed_form:
                k = int(round(t / self._dt))
                for kk in (k - 1, k, k + 1):
                    if 0 < kk <= self._n_steps and kk not in self._samples:
                        self.extra_samples.add(kk)
                        added = True
        if added:
            self._build()

    def _evaluate_constraints(self, gains: Gains, plant: OperatingPoint, g_values):
        """Every limit re-evaluated exactly (full horizons, exact margins) at every model; worst case reported."""
        lim, tol = self.limits, self.spec.verify_tolerance
        out, worst, models = [], {}, []
        rows = []
        for i, (fm, fk, fi) in enumerate(self.all_factors):
            op = OperatingPoint(plant.mass * fm, plant.stiffness * fk, plant.current_gain * fi, "model")
            system = self.model.closed_loop(gains.vector, op)
            entry = {"mass_factor": fm, "stiffness_factor": fk, "current_gain_factor": fi,
                     "spectral_abscissa": system.spectral_abscissa}
            if system.spectral_abscissa >= 0:
                rows.append(("stable", i, system.spectral_abscissa, 0.0, "upper", None))
                models.append(entry)
                continue
            model_i = self.model
            ev = evaluate_design(_WithPlant(model_i, op), self.scenarios, gains.vector, self.problem.scenarios.descent.duration)
            poles = system.poles
            damping = min((-p.real / abs(p) for p in poles if abs(p) > 0), default=1.0)
            entry.update({"decay_rate": -system.spectral_abscissa, "min_damping": damping})
            for s, met in ev.metrics.items():
                entry[f"peak_gap_error_{s}"] = met["peak_gap_error"]
                entry[f"peak_coil_current_{s}"] = met["peak_coil_current"]
            if not self.closed_form:
                rob = robustness(model_i.loop_gain(gains.vector, op))
                entry["robustness"] = rob.to_dict()
                for key, value in rob.to_dict().items():
                    if isinstance(value, float):
                        worst.setdefault(key, []).append(value)
            models.append(entry)
            limit = self.problem.limits.coil_ampere_turns
            for s, met in ev.metrics.items():
                if lim.coil_limit_scenarios == "all" and not self.closed_form:
                    rows.append((f"peak coil current, {s}", i, met["peak_coil_current"], limit, "upper", met["peak_coil_current_time"]))
                bound = {"gust": lim.gust_gap, "descent": lim.descent_gap, "step": lim.step_gap, "combined": lim.combined_gap}[s]
                if bound > 0 and not self.closed_form:
                    rows.append((f"peak gap error, {s}", i, met["peak_gap_error"], bound, "upper", met["peak_gap_error_time"]))
            if not self.closed_form:
                r = entry["robustness"]
                if lim.max_sensitivity > 0:
                    rows.append(("Ms", i, r["Ms"], lim.max_sensitivity, "upper", None))
                if lim.phase_margin > 0:
                    rows.append(("phase margin", i, r["phase_margin"], lim.phase_margin, "lower", None))
                if lim.delay_margin > 0:
                    rows.append(("delay margin", i, r["delay_margin"], lim.delay_margin, "lower", None))
                if lim.gain_margin_upper > 0:
                    rows.append(("upper gain margin", i, r["gain_margin_upper"], lim.gain_margin_upper, "lower", None))
                if lim.gain_margin_lower > 0:
                    rows.append(("lower gain margin", i, r["gain_margin_lower"], lim.gain_margin_lower, "upper", None))
                if lim.damping_min > 0:
                    rows.append(("closed-loop damping", i, damping, lim.damping_min, "lower", None))
                if lim.decay_rate_min > 0:
                    rows.append(("decay rate", i, -system.spectral_abscissa, lim.decay_rate_min, "lower", None))
        # Worst case over the models, one row per limit.
        by_name: dict = {}
        for name, i, value, bound, sense, t in rows:
            cur = by_name.get(name)
            worse = cur is None or (value > cur[1] if sense == "upper" else value < cur[1])
            if worse:
                by_name[name] = (i, value, bound, sense, t)
        for name, (i, value, bound, sense, t) in by_name.items():
            if name == "stable":
                out.append({"name": "closed-loop stability", "value": value, "bound": 0.0, "sense": "upper",
                            "model": i, "active": False, "satisfied": False, "nlp_value": None, "time": None})
                continue
            satisfied = value <= bound * (1 + tol) if sense == "upper" else value >= bound * (1 - tol)
            active = abs(value - bound) <= tol * abs(bound)
            out.append({"name": name, "value": float(value), "bound": float(bound), "sense": sense, "model": i,
                        "active": bool(active), "satisfied": bool(satisfied), "nlp_value": self._nlp_value(name, g_values),
                        "time": t})
        robust = {k: (max(v) if k in ("Ms", "gain_margin_lower") else min(v)) for k, v in worst.items()}
        return out, robust, models

    def _nlp_value(self, name: str, g_values) -> float | None:
        """The NLP's own (sampled) value of a time-domain limit, worst over its rows, in SI."""
        groups = self._groups.get(name)
        if not groups:
            return None
        values = [np.max(np.abs(g_values[a:b])) * scale for a, b, scale in groups if b > a]
        return float(max(values)) if values else None


@dataclass(frozen=True)
class _WithPlant:
    """A LoopModel view pinned to one plant model, so evaluate_design evaluates that model."""

    model: object
    plant: OperatingPoint

    def closed_loop(self, gains, plant=None):
        return self.model.closed_loop(gains, plant or self.plant)


def tune(problem) -> TuneResult:
    """Build and solve the problem's tuning NLP once."""
    return Tuner(problem).solve()
