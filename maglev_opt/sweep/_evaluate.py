"""One worker's evaluator: closed form, tuned design, certificate and metrics at each point of a work unit."""

from __future__ import annotations

import json
import math
import threading
import time

from ..analysis.responses import worksheet_scenarios
from ..design.analytic import Gains, closed_form_of
from ..errors import DesignFailure
from ..model.loop_model import loop_model
from ..model.magnet import operating_point
from ..problem import Problem, parse_document
from ..results import RATE
from ._grid import GridPoint, sweep_grid
from ._metrics import PEAK_OUTPUTS, dominant_mode, loop_figures, scenario_peaks

SCENARIOS = ("gust", "descent", "step", "combined")
GAIN_COLUMNS = {k: Gains.UNITS[k] for k in ("Ka", "Kv", "Ki", "Kf", "omega_z")}
METRIC_COLUMNS = {
    "spectral_abscissa": RATE, "bandwidth": "rad/s", "damping": "1", "Ms": "1",
    "gain_margin_lower": "1", "gain_margin_upper": "1", "phase_margin": "rad", "delay_margin": "s",
    "certified": "bool", "decay_rate": RATE,
    **{f"{sc}_{stem}": ("m" if stem == "peak_gap_error" else "A") for sc in SCENARIOS for stem in PEAK_OUTPUTS.values()},
}
DESIGN_COLUMNS = {**GAIN_COLUMNS, **METRIC_COLUMNS}
PLANT_COLUMNS = {"stiffness": "N/m", "current_gain": "N/A", "ampere_turns": "A", "force": "N", "omega_ol": "rad/s"}
#: Columns that depend on the machine, not on the problem (left out when two runs are compared).
NONDETERMINISTIC = ("seconds", "tuned_solver")


def design_figures(model, scenarios, certify, gains, plant) -> dict:
    """Every DESIGN_COLUMNS value for ``gains`` on ``plant``; an unstable loop gets its poles only."""
    row = dict(zip(("Ka", "Kv", "Ki", "Kf"), map(float, gains)))
    Ka, Kv = row["Ka"], row["Kv"]
    wz = 2.0 / Kv if Kv > 0 else None
    row["omega_z"] = wz if wz is not None and math.isclose(Ka * wz * wz, 1.0, rel_tol=1e-9) else None
    system = model.closed_loop(gains, plant=plant)
    row["spectral_abscissa"] = system.spectral_abscissa
    row.update(dominant_mode(system))
    if system.spectral_abscissa >= 0:
        row["certified"] = 0 if certify is not None else None
        return row
    row.update(scenario_peaks(model, gains, plant, {name: scenarios[name] for name in SCENARIOS}))
    # Margins with the exact delay: the loop without its Pade states times e^{-jwT}, as the tuner's check.
    row.update(loop_figures(model.without_delay.loop_gain(gains, plant=plant), delay=model.delay))
    if certify is not None:
        cert = certify(system.A, use_lmi=False)  # P from the Lyapunov equation (fast); the meaning is certify_loop's
        row["certified"] = int(cert.certified)
        row["decay_rate"] = cert.decay_rate if cert.certified else None
    return row


class PointEvaluator:
    """Built once per worker: the loop model, the scenarios and (when available) one Tuner reused at every point."""

    def __init__(self, problem: Problem):
        self.problem = problem
        self.spec = problem.section("sweep")
        self.grid = sweep_grid(problem)
        self.model = loop_model(problem)
        self.scenarios = worksheet_scenarios(problem)
        self.certify = None
        if self.spec.certificate:
            from ..certify.policy import certify_loop

            self.certify = certify_loop  # the one policy: exact check and rounding coverage, as `certify` requires
        self.tuner = None
        self.tuner_status = "off" if self.spec.tuning == "off" else None
        self.tuner_message = None
        if self.tuner_status is None:
            try:
                from ..design.tuning import Tuner
            except ImportError as exc:
                self.tuner_status, self.tuner_message = "tuner_unavailable", f"maglev_opt.design.tuning does not import ({exc})"
            else:
                try:
                    self.tuner = Tuner(problem, closed_form=self.spec.tuning == "closed_form")
                except Exception as exc:  # a tuner that cannot be built is recorded at every point, not fatal
                    self.tuner_status, self.tuner_message = "error", f"Tuner could not be built: {exc.__class__.__name__}: {exc}"

    def _normal_conducting_point(self, point: GridPoint):
        """(loop model, tuner) of the point's own problem: the sweep's keys set to the point's values (SI, written with
        their SI units), validated as a file would be."""
        values = {f"plant.{axis.key}": f"{value!r} {axis.unit}" for axis, value in zip(self.grid.axes, point.values)}
        problem = self.problem.with_(values)
        tuner = None
        if self.tuner is not None:
            from ..design.tuning import Tuner

            tuner = Tuner(problem, closed_form=self.spec.tuning == "closed_form")
        return loop_model(problem), tuner

    def evaluate_chunk(self, points: list[GridPoint], skip: set[int] = frozenset()) -> list[dict]:
        """Rows for ``points`` in order, warm-starting the tuner along them; rows in ``skip`` are solved but not returned.

        Solving the skipped (already stored) points keeps the warm-start chain,
        and so every tuned result, identical to an uninterrupted run.
        """
        rows, warm = [], None
        for point in points:
            row, warm = self.evaluate(point, warm)
            if point.index not in skip:
                rows.append(row)
        return rows

    def evaluate(self, point: GridPoint, warm_start=None) -> tuple[dict, object]:
        t0 = time.perf_counter()
        row: dict = {"idx": point.index}
        for axis, i, value in zip(self.grid.axes, point.indices, point.values):
            row[f"i_{axis.key}"] = i
            row[axis.key] = value
        messages = []
        try:
            plant = operating_point(self.grid.plant_at(self.problem.plant, point))
            row.update(stiffness=plant.stiffness, current_gain=plant.current_gain, ampere_turns=plant.ampere_turns,
                       force=plant.force, omega_ol=plant.omega_ol)
        except (ValueError, ZeroDivisionError, ArithmeticError) as exc:
            row.update(status="failed", cf_status="error", tuned_status="error", message=f"operating point: {exc}",
                       seconds=time.perf_counter() - t0)
            return row, warm_start
        model, tuner = self.model, self.tuner
        if model.coil is not None:
            # A normal-conducting magnet's coil moves with the point (L0 = 2 K N^2 / z0, I0, B0 = mu0 N I0 / (2 z0)), and
            # its limits with it (I_max - I0, V_max - R I0, B_sat - B0, the rate at the smallest gap): the point's own
            # problem gives its loop, its limits and its tuner.
            try:
                model, tuner = self._normal_conducting_point(point)
            except Exception as exc:  # a point whose problem is not valid (a limit below the operating point) is data
                row.update(status="failed", cf_status="error", tuned_status="error", message=f"the point's magnet: {exc}",
                           seconds=time.perf_counter() - t0)
                return row, warm_start
            plant = model.plant
        cf = None
        try:
            design = closed_form_of(model, self.problem.spec.damping, self.problem.spec.bandwidth, plant)
            cf = design_figures(model, self.scenarios, self.certify, design.gains.vector, plant)
            row["cf_status"] = "ok" if cf["spectral_abscissa"] < 0 else "unstable"
            row.update({f"cf_{k}": v for k, v in cf.items()})
        except DesignFailure as exc:
            row["cf_status"] = "design_failed"
            messages.append(f"closed form: {exc}")
        except Exception as exc:  # a numerical failure at one point is data, not the end of the sweep
            row["cf_status"] = "error"
            messages.append(f"closed form: {exc.__class__.__name__}: {exc}")
        if cf is not None and tuner is not None and not tuner.closed_form:
            try:
                # The closed form's broken limits, by the tuner's own independent check (the heatmaps show them).
                broken = [c.name for c in tuner.posing.check(design.gains, plant).limits if not c.satisfied]
                row["cf_violated_limits"] = "; ".join(broken) or "none"
            except Exception as exc:  # data, not the end of the sweep
                messages.append(f"closed-form check: {exc.__class__.__name__}: {exc}")
        tuned = None
        if tuner is None:
            row["tuned_status"] = self.tuner_status
            if self.tuner_message:
                messages.append(self.tuner_message)
        else:
            try:
                result = tuner.solve(plant, warm_start=warm_start)
                row["tuned_status"] = result.status.value
                row["tuned_objective"] = result.objective
                row["tuned_solver"] = json.dumps(result.solver, default=str)
                if result.ok:
                    # The limits that decide the optimum (within tune.verify_tolerance of their bounds).
                    row["tuned_active_limits"] = "; ".join(c.name for c in result.constraints if c.active) or "none"
                least = result.solver.get("least_violation")
                if least is not None:
                    # No design found: how far from feasible, and which limits fight (the feasibility phase's point).
                    row["tuned_least_violation"] = least["least_max_normalized_violation"]
                    row["tuned_binding_limits"] = "; ".join(least["binding_limits"])
                if result.ok and result.warm_start is not None:
                    warm_start = result.warm_start  # only a verified point seeds the next one
                if result.gains is not None:
                    tuned = design_figures(model, self.scenarios, self.certify, result.gains.vector, plant)
                    row.update({f"tuned_{k}": v for k, v in tuned.items()})
                if not result.ok:
                    messages.extend(str(m) for m in result.messages[:2])
            except Exception as exc:
                row["tuned_status"] = "error"
                messages.append(f"tuner: {exc.__class__.__name__}: {exc}")
        if cf is not None and tuned is not None and row["tuned_status"] == "optimal":
            for k in DESIGN_COLUMNS:
                a, b = cf.get(k), tuned.get(k)
                if k != "certified" and a is not None and b is not None:
                    row[f"diff_{k}"] = b - a
            a, b = cf.get("gust_peak_gap_error"), tuned.get("gust_peak_gap_error")
            if a and b is not None:
                row["tuning_gain"] = 1.0 - b / a
        row["status"] = "ok" if row.get("cf_status") == "ok" and row["tuned_status"] in ("optimal", "tuner_unavailable", "off") else "failed"
        row["message"] = "; ".join(messages) if messages else None
        row["seconds"] = time.perf_counter() - t0
        return row, warm_start


# --------------------------------------------------------------------------- worker entry points

_local = threading.local()  # one evaluator per worker thread (Dask threads, pool processes)


def evaluator_for(source: str, document: dict, digest: str) -> PointEvaluator:
    """The calling worker's evaluator for this problem, built on first use and then reused."""
    cached = getattr(_local, "evaluator", None)
    if cached is None or cached[0] != digest:
        from ..parallel import single_threaded_blas

        single_threaded_blas()
        cached = (digest, PointEvaluator(parse_document(source, document)))
        _local.evaluator = cached
    return cached[1]


def run_chunk(source: str, document: dict, digest: str, indices: list[tuple[int, ...]], skip: list[int]) -> list[dict]:
    """Evaluate one work unit (picklable arguments only: it runs in pool processes and on Dask workers)."""
    ev = evaluator_for(source, document, digest)
    points = [ev.grid.point(tuple(ix)) for ix in indices]
    return ev.evaluate_chunk(points, set(skip))
