"""The tuning NLP's rows on peaks, not samples: one row per local peak of every limited response and per feature of
the loop gain, each with its exact gradient in the tuned variables.

The rows read the quantities the pure check reads (:mod:`maglev_opt.analysis.check`), through the same delay models:

- **time rows**: every local peak of |y| near its bound (gap error, coil current, ramp rate; each scenario and sign
  pattern; every model that carries the scenario), tracked by Newton's method from where it was at the previous
  evaluation, its gradient taken at its own time (envelope theorem, :func:`~maglev_opt.analysis.modal.peak_gradients`);
- **frequency rows** with the exact e^{-jwT}: every local peak of |S| (Ms), every gain crossover (phase and delay
  margins, the crossover moving with the design by the implicit function theorem), every phase crossover (gain
  margins);
- **pole rows**: the rightmost eigenvalues of the problem's own delay model (stability, decay rate, damping), of the
  delay-free loop (the exact delay's Nyquist premise) and of the accurate model (its responses exist);
- **objective rows**: the epigraph t >= |y_p| / scale of the objective's peaks.

A row set is fixed for one solve; the tuner rescans at the solution and re-solves where a peak it did not carry
breaks its bound (:mod:`.tuning`). Each row is normalized, c(x) >= 0 where the limit holds with its stated accuracy
to spare, so the NLP lands on the check's bound less the check's tolerance, and no back-off is needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..analysis.check import TIME_PADE_ORDER, time_structure
from ..analysis.frequency import LoopGains, features
from ..analysis.limits import ACCURACY, TIME_KINDS, LimitSpec, time_kinds
from ..analysis.modal import (
    ModalLoops,
    Peaks,
    ScenarioSet,
    eigenbasis_derivatives,
    peak_gradients,
    refine_peaks,
    sampled_maxima,
    sampled_peaks,
    scan_grid,
)
from ..linalg import balancing_batch
from ..model.closed_loop import buffered_derivatives, derivative_shapes, peak_delayed, peak_shifted, unpack

__all__ = ["LoopData", "RowSet", "Rows", "Parametrization"]

#: Peaks at least this fraction of their bound (or of the objective's largest) become rows; the rescan at the
#: solution adds any other that breaks its bound.
NEAR = 0.4
#: A peak under this share of its limit's worst peak (over the models and sign patterns) carries no row.
WORST_SHARE = 0.8
#: Rightmost eigenvalues per model that carry a stability row: the problem's own model, the delay-free loop (the
#: exact delay's Nyquist premise), the accurate model (its responses exist).
POLE_ROWS = (2, 1, 2)
#: Stability rows hold Re(lambda) <= -STABILITY_MARGIN * bandwidth (the check decides stability exactly).
STABILITY_MARGIN = 1e-6


@dataclass(frozen=True)
class Parametrization:
    """Gains from the NLP's variables: log factors on the closed form at the plant (every variable O(1)).

    double_zero: z = (log wz/wz_ref, log Ki/Ki_ref, log Kf/Kf_ref), Ka = 1/wz^2, Kv = 2/wz (the worksheet's structure);
    independent: z = the log factors of Ka, Kv, Ki, Kf.
    """

    reference: tuple[float, float, float, float]  # the closed form's [Ka, Kv, Ki, Kf]
    independent: bool = False

    @property
    def size(self) -> int:
        return 4 if self.independent else 3

    @property
    def names(self) -> tuple[str, ...]:
        return ("Ka", "Kv", "Ki", "Kf") if self.independent else ("omega_z", "Ki", "Kf")

    def gains(self, z) -> np.ndarray:
        ka, kv, ki, kf = self.reference
        z = np.asarray(z, dtype=float)
        if self.independent:
            return np.array([ka, kv, ki, kf]) * np.exp(z[:4])
        wz = 2.0 / kv * math.exp(z[0])
        return np.array([1.0 / wz**2, 2.0 / wz, ki * math.exp(z[1]), kf * math.exp(z[2])])

    def jacobian(self, z) -> np.ndarray:
        """d gains / d z, (4, size)."""
        g = self.gains(z)
        if self.independent:
            return np.diag(g)
        J = np.zeros((4, 3))
        J[0, 0], J[1, 0], J[2, 1], J[3, 2] = -2.0 * g[0], -g[1], g[2], g[3]
        return J

    def variable_values(self, gains) -> tuple[float, ...]:
        """The physical value of each variable (wz, Ki, Kf or the four gains) at ``gains``."""
        ka, kv, ki, kf = gains
        return (ka, kv, ki, kf) if self.independent else (2.0 / kv, ki, kf)


def _batches(parts, gains, P, loop_parameters):
    """Per (kind, structure, loop parameters) of ``parts``: ((A, B, C, D), (dA, dB, dC, dD)) at the N plants of P (3, N),
    with ``gains`` (4,) for all or (4, N) one column per plant: the matrices (N, ., .) and their gain derivatives
    (N, 4, ., .), from one call of one CasADi Function."""
    N = P.shape[1]
    key = tuple((k, s) for k, s, _ in parts)
    f = buffered_derivatives(key, N)
    shapes = _shapes(key)
    G = np.asarray(gains, dtype=float)
    G = G if G.ndim == 2 else np.repeat(G[:, None], N, axis=1)
    L = np.repeat(np.asarray(parts[0][2], dtype=float)[:, None], N, axis=1)
    arrays = unpack(f(G, P, L)[0], shapes)
    result = []
    for j in range(len(parts)):
        mats = arrays[8 * j: 8 * j + 4]
        jacs = [J.reshape(N, mats[i].shape[2], mats[i].shape[1], 4).transpose(0, 3, 2, 1)
                for i, J in enumerate(arrays[8 * j + 4: 8 * j + 8])]
        result.append((mats, jacs))
    return result


_SHAPES: dict = {}


def _shapes(key) -> list:
    if key not in _SHAPES:
        _SHAPES[key] = derivative_shapes(key)
    return _SHAPES[key]


def _eigen_derivatives(loops: ModalLoops, dA: np.ndarray) -> np.ndarray:
    """The eigenvalues' derivatives (N, 4, n): the diagonal of W^-1 dA W (simple eigenvalues)."""
    return np.einsum("mpkj,mjk->mpk", loops.Winv[:, None] @ dA, loops.W)


@dataclass
class LoopData:
    """Everything the rows read at N loops (a model set, or several designs' model sets one after the other): the
    accurate model's modal form with the eigenbasis derivatives, the eigenvalues of the problem's model and of the
    delay-free loop with their derivatives, and the delay-free loop gain with its matrices' derivatives."""

    time: ModalLoops
    time_Ahat: np.ndarray
    time_dB: np.ndarray
    time_dC: np.ndarray
    time_dD: np.ndarray
    own: ModalLoops
    own_dlam: np.ndarray  # (N, 4, n) eigenvalue derivatives
    free: ModalLoops | None
    free_dlam: np.ndarray | None
    loop_gain: LoopGains | None
    loop_gain_derivatives: tuple | None  # (dA (N,4,n,n), db (N,4,n), dc (N,4,n), dd (N,4))

    @property
    def scales(self) -> dict:
        return {name: getattr(self, name).scale for name in ("time", "own", "free", "loop_gain") if getattr(self, name) is not None}

    @property
    def time_dlam(self) -> np.ndarray:
        return np.einsum("mpkk->mpk", self.time_Ahat)

    @classmethod
    def at(cls, loop, gains, P, *, order: int = TIME_PADE_ORDER, frequency: bool = True, scales: dict | None = None) -> LoopData:
        """The data at the N plants of P (3, N), ``gains`` (4,) or (4, N); ``scales`` the balancings of nearby designs
        (:attr:`scales`: any power-of-two balancing is an exact similarity)."""
        scales = scales or {}
        fm = loop.without_delay
        # The delay-free loop's parameters are the loop's (its structure ignores the delay entry).
        parts = [("peak", time_structure(loop, order), loop.loop_parameters), ("closed", loop.structure, loop.loop_parameters)]
        if frequency:
            if loop.delay > 0:
                parts.append(("closed", fm.structure, loop.loop_parameters))
            parts.append(("loop_gain", fm.structure, loop.loop_parameters))
        got = _batches(parts, gains, P, loop.loop_parameters)
        (A, B, C, D), (dA, dB, dC, dD) = got[0]
        time = ModalLoops.of(A, B, C, D, scales.get("time"))
        (Ao, Bo, Co, Do), (dAo, *_) = got[1]
        own = ModalLoops.of(Ao, Bo[:, :, :1], Co[:, :1], Do[:, :1, :1], scales.get("own"))
        free = free_dlam = lg = lgd = None
        if frequency:
            if loop.delay > 0:
                (Af, Bf, Cf, Df), (dAf, *_) = got[2]
                free = ModalLoops.of(Af, Bf[:, :, :1], Cf[:, :1], Df[:, :1, :1], scales.get("free"))
                free_dlam = _eigen_derivatives(free, dAf)
            (AL, BL, CL, DL), (dAL, dBL, dCL, dDL) = got[-1]
            lg = LoopGains.of(AL, BL[:, :, 2], -CL[:, 0, :], -DL[:, 0, 2], loop.delay, scales.get("loop_gain"))
            lgd = (dAL, dBL[:, :, :, 2], -dCL[:, :, 0, :], -dDL[:, :, 0, 2])
        return cls(time, eigenbasis_derivatives(time, dA), dB, dC, dD, own, _eigen_derivatives(own, dAo), free, free_dlam, lg, lgd)


@dataclass
class TimeRows:
    """Tracked time peaks: the peak (model, output, scenario instance, time), the row's bound (already divided by
    1 + the stated accuracy) or nan for an objective row, and its limit's index in the spec (-1: objective)."""

    peaks: Peaks
    bound: np.ndarray  # (P,) effective bound; nan for objective rows
    limit: np.ndarray  # (P,) index into spec.items, -1 for the objective

    def take(self, index) -> TimeRows:
        return TimeRows(self.peaks.take(index), self.bound[index], self.limit[index])


@dataclass
class FrequencyRows:
    kind: np.ndarray  # (F,) "Ms", "phase_margin", "delay_margin", "gain_margin_upper", "gain_margin_lower"
    model: np.ndarray
    omega: np.ndarray
    bound: np.ndarray
    limit: np.ndarray

    def take(self, index) -> FrequencyRows:
        return FrequencyRows(self.kind[index], self.model[index], self.omega[index], self.bound[index], self.limit[index])

    @classmethod
    def empty(cls) -> FrequencyRows:
        return cls(*(np.zeros(0, dtype=d) for d in (object, int, float, float, int)))


@dataclass
class PoleRows:
    family: np.ndarray  # (Q,) 0 own model, 1 delay-free loop, 2 accurate time model
    model: np.ndarray
    rank: np.ndarray  # r-th rightmost eigenvalue (counting a conjugate pair once); r-th least damped for damping
    what: np.ndarray  # "stability", "decay_rate", "damping", "objective" (max_decay_rate)
    bound: np.ndarray
    limit: np.ndarray

    def take(self, index) -> PoleRows:
        return PoleRows(*(getattr(self, f)[index] for f in ("family", "model", "rank", "what", "bound", "limit")))


@dataclass
class RowSet:
    """The rows of one solve: tracked time peaks, frequency features and eigenvalues (model indices of one model set),
    and the balancings of the design they were found at (reused while the solve moves nearby)."""

    time: TimeRows
    frequency: FrequencyRows
    poles: PoleRows
    scales: dict = field(default_factory=dict)

    @property
    def size(self) -> int:
        return len(self.time.peaks) + len(self.frequency.kind) + len(self.poles.family)

    def limit_mask(self) -> np.ndarray:
        """The rows that are limits (not the objective's epigraph), in row order."""
        return np.concatenate([self.time.limit >= 0, np.ones(len(self.frequency.kind), dtype=bool), self.poles.what != "objective"])

    def stability_mask(self) -> np.ndarray:
        """The stability rows (hard in the feasibility phase), in row order."""
        return np.concatenate([np.zeros(len(self.time.peaks) + len(self.frequency.kind), dtype=bool), self.poles.what == "stability"])

    def without_objective(self) -> RowSet:
        """The same rows less the objective's epigraph (the feasibility phase)."""
        keep = np.flatnonzero(self.time.limit >= 0)
        return RowSet(self.time.take(keep), self.frequency, self.poles, self.scales)


def _offset(rows: RowSet, offset: int) -> RowSet:
    pk = rows.time.peaks
    peaks = Peaks(pk.model + offset, pk.output, pk.scenario, pk.tau, pk.value, pk.edge)
    f, q = rows.frequency, rows.poles
    return RowSet(TimeRows(peaks, rows.time.bound, rows.time.limit),
                  FrequencyRows(f.kind, f.model + offset, f.omega, f.bound, f.limit),
                  PoleRows(q.family, q.model + offset, q.rank, q.what, q.bound, q.limit), rows.scales)


def _stacked(rowsets: list[RowSet], M: int) -> RowSet:
    """One row set of several designs' row sets, each design's models after the previous design's (offset by M)."""
    parts = [_offset(r, k * M) for k, r in enumerate(rowsets)]
    time = TimeRows(Peaks.concatenate([p.time.peaks for p in parts]), np.concatenate([p.time.bound for p in parts]),
                    np.concatenate([p.time.limit for p in parts]))
    freq = FrequencyRows(*(np.concatenate([getattr(p.frequency, f) for p in parts])
                           for f in ("kind", "model", "omega", "bound", "limit")))
    poles = PoleRows(*(np.concatenate([getattr(p.poles, f) for p in parts]) for f in ("family", "model", "rank", "what", "bound", "limit")))
    scales = {}
    for name in rowsets[0].scales:
        if all(name in r.scales and r.scales[name] is not None for r in rowsets):
            scales[name] = np.concatenate([r.scales[name] for r in rowsets])
    return RowSet(time, freq, poles, scales)


def _same_data(last: tuple, z: np.ndarray, scales: dict | None) -> bool:
    """Whether the loop data ``last`` (z, given balancings?, data, dgz) are those of ``z`` with ``scales``."""
    z_last, given, data, _ = last
    if z_last.shape != z.shape or not np.array_equal(z_last, z):
        return False
    if not scales:
        return not given
    used = data.scales
    return set(used) == set(scales) and all(np.array_equal(used[k], scales[k]) for k in used)


class Rows:
    """The rows of one channel's NLP: built once for its loop, model set and limits; evaluated at many points, several
    at once (the multistart's starts share every numpy call).

    Variables x = (z, [t]) for a peak objective (t the epigraph on the objective over ``objective_scale``), (z, alpha)
    for max_decay_rate (alpha in units of the spec's bandwidth), z alone for ise_gust; z the :class:`Parametrization`.
    """

    def __init__(self, loop, models, spec: LimitSpec, parametrization: Parametrization, *, plant=None, bandwidth: float,
                 order: int = TIME_PADE_ORDER, bound_scale: dict | None = None):
        self.loop, self.models, self.spec, self.param = loop, models, spec, parametrization
        self.plant = plant or loop.plant
        self.P = models.parameters(self.plant)
        self.M = self.P.shape[1]
        self.order = order
        self.bandwidth = bandwidth
        self.structure = time_structure(loop, order)
        self.shifts = np.array([loop.delay if s else 0.0 for s in peak_shifted(self.structure)])
        self.kinds = time_kinds(self.structure)  # the time limits' kinds of the peak outputs, in order
        self.instances, parts = [], []
        for s in spec.scenarios:
            for j, v in enumerate((s, *s.variants)):
                self.instances.append((s.name, j))
                parts.append(v)
        self.scenarios = ScenarioSet.of(parts)
        self.bound_scale = dict(bound_scale or {})
        self._bounds: dict[int, float] = {}
        self._bound_array: np.ndarray | None = None
        # The last designs' loop data: the solver rescans and re-evaluates at the point it stopped at, and evaluates a
        # round's start where it scanned it (see :meth:`_data`).
        self._last: tuple | None = None
        # Which limit item each (instance, output) row reads, and which models carry each instance.
        self.item_index = np.full((len(self.instances), len(self.kinds)), -1)
        for k, item in enumerate(spec.items):
            if item.key.kind in TIME_KINDS:
                o = self.kinds.index(item.key.kind)
                for s, (base, _) in enumerate(self.instances):
                    if base == item.key.scenario:
                        self.item_index[s, o] = k
        self.carry = np.array([[pm.carries(base) for pm in models] for base, _ in self.instances])  # (S, M)
        self.objective = spec.objective
        pick = spec.objective_scenario()
        self.objective_of = np.zeros((len(self.instances), len(self.kinds)), dtype=bool)
        if pick is not None:
            for s, (base, _) in enumerate(self.instances):
                if base == pick[0]:
                    self.objective_of[s, self.kinds.index(pick[1])] = True
        self.peak_objective = pick is not None
        self.objective_scale = 1.0
        self.n_z = parametrization.size
        self.n_x = self.n_z + (1 if (self.peak_objective or self.objective == "max_decay_rate") else 0)

    @property
    def has_time_rows(self) -> bool:
        return bool((self.item_index >= 0).any() or self.objective_of.any())

    # ------------------------------------------------------------------ bounds
    def effective_bound(self, k: int) -> float:
        """The bound a row of limit k holds its value to: the bound less the value's stated accuracy (an upper bound
        over 1 + accuracy, a lower one times it), times the caller's bound_scale for that limit's key."""
        if k not in self._bounds:
            item = self.spec.items[k]
            kind = item.key.kind
            if kind in TIME_KINDS:
                delayed = peak_delayed(self.structure)[self.kinds.index(kind)] and self.loop.delay > 0
                accuracy = ACCURACY["delayed" if delayed else "smooth"]
            elif kind in ("damping", "decay_rate"):
                accuracy = ACCURACY["poles"]
            else:
                accuracy = ACCURACY["frequency"]
            scale = self.bound_scale.get(item.key, 1.0)
            # The NLP reads the check's own delay model, so its value is the check's: the stated accuracy, and SLSQP's
            # feasibility tolerance (rows hold to 1e-9 where the vertex polish cannot tighten them to 1e-12), keep
            # the check's strict line.
            accuracy = accuracy + 2e-9
            self._bounds[k] = item.bound * scale / (1.0 + accuracy) if item.sense == "upper" else item.bound / scale * (1.0 + accuracy)
        return self._bounds[k]

    @property
    def effective_bounds(self) -> np.ndarray:
        """:meth:`effective_bound` of every limit, by index (nan past the last: the objective's rows, index -1)."""
        if self._bound_array is None:
            self._bound_array = np.array([self.effective_bound(k) for k in range(len(self.spec.items))] + [math.nan])
        return self._bound_array

    # ------------------------------------------------------------------ designs -> loop data
    def _data(self, X: np.ndarray, scales: dict | None = None) -> tuple[LoopData, np.ndarray]:
        """The loop data of the designs X (K, n_x), their models one design after another, and d gains / d z (K, 4, n_z).

        The data depend on the designs' z and the balancings only, so the last call's data serve again (the same
        numbers, not nearly the same) when z is the same and the balancings asked for are the ones those data used
        (a fresh balancing only where that one was fresh too)."""
        z = np.array(X[:, : self.n_z], dtype=float)
        if self._last is not None and _same_data(self._last, z, scales):
            return self._last[2], self._last[3]
        K = len(X)
        gains = np.stack([self.param.gains(x) for x in z])
        G = gains.T if K == 1 else np.repeat(gains.T, self.M, axis=1)
        P = self.P if K == 1 else np.tile(self.P, (1, K))
        data = LoopData.at(self.loop, G[:, 0] if K == 1 else G, P, order=self.order, frequency=not self.spec.closed_form,
                           scales=scales)
        dgz = np.stack([self.param.jacobian(x) for x in z])
        self._last = (z, bool(scales), data, dgz)
        return data, dgz

    # ------------------------------------------------------------------ the scan: which rows
    def scan(self, x, near: float = NEAR) -> RowSet:
        """Every feature near its bound at x: the rows of the next solve."""
        return self.scan_many(np.atleast_2d(np.asarray(x, dtype=float)), near)[0]

    def scan_many(self, X, near: float = NEAR) -> list[RowSet]:
        """:meth:`scan` of each design of X (K, n_x), in one batched evaluation."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        data, _ = self._data(X)
        K = len(X)
        time = self._scan_time(data, near, K)
        freq = self._scan_frequency(data, near, K)
        out = []
        for k in range(K):
            scales = {name: v[k * self.M:(k + 1) * self.M] for name, v in data.scales.items()}
            tk = time.take(np.flatnonzero(time.peaks.model // self.M == k))
            tk = TimeRows(Peaks(tk.peaks.model - k * self.M, tk.peaks.output, tk.peaks.scenario, tk.peaks.tau, tk.peaks.value,
                                tk.peaks.edge), tk.bound, tk.limit)
            fk = freq.take(np.flatnonzero(freq.model // self.M == k))
            fk = FrequencyRows(fk.kind, fk.model - k * self.M, fk.omega, fk.bound, fk.limit)
            out.append(RowSet(tk, fk, self._pole_rows(data), scales))
        return out

    def _scan_time(self, data: LoopData, near: float, K: int) -> TimeRows:
        loops = data.time
        ok = (loops.spectral_abscissa < 0) & ~loops.defective
        if not ok.any() or not self.has_time_rows:
            return TimeRows(Peaks.empty(), np.zeros(0), np.zeros(0, dtype=int))
        good = np.flatnonzero(ok)
        sub = loops.subset(good)
        outputs = list(range(len(self.kinds)))
        S = self.scenarios
        # The coarse delay model ranks and leads; the accurate one's rows are what the check reads: a finer scan.
        fine = self.order >= TIME_PADE_ORDER
        tau = scan_grid(sub, S, outputs, float(S.horizons.max()), resolution=0.4 if fine else 0.7, floor=1e-10 if fine else 1e-7)
        sampled, lo, hi = sampled_peaks(sub, S, outputs, tau, S.horizons[:, None] - self.shifts[None, :], keep=4)
        # On the samples, with room to grow.
        chosen = self._choose(sampled.scenario, good[sampled.model], sampled.output, sampled.size, near, slack=0.95)
        found = refine_peaks(sub, S, sampled.take(chosen), lo[chosen], hi[chosen])
        found = Peaks(good[found.model], found.output, found.scenario, found.tau, found.value, found.edge)
        size = np.abs(found.value)
        # A peak of the objective's output that is also limited (the gust's gap) is two rows: its limit and the epigraph.
        rows_limit = self._choose(found.scenario, found.model, found.output, size, near, objective=False)
        rows_objective = self._choose(found.scenario, found.model, found.output, size, near, limits=False)
        k = np.concatenate([self.item_index[found.scenario[rows_limit], found.output[rows_limit]], np.full(len(rows_objective), -1)])
        bounds = self.effective_bounds[k]  # index -1 (the objective's rows): nan
        return TimeRows(found.take(np.concatenate([rows_limit, rows_objective])), bounds, k.astype(int))

    def _choose(self, scenario, model, output, size, near: float, slack: float = 1.0, *, limits: bool = True,
                objective: bool = True) -> np.ndarray:
        """Indices of the peaks that are rows, per design (``model`` // M): each limit's worst peak over its models and
        sign patterns, always, far from its bound or not (a solve from a far start that moves a long way must see the
        limits it runs into: without them its first round ended 4.6x past the ramp rate); the others at least ``near``
        of the bound and WORST_SHARE of the worst (the rescan at a solution catches one that overtakes); the
        objective's peaks within half of its largest. ``slack`` < 1 widens each threshold (a choice made on samples)."""
        M, n_items = self.M, len(self.spec.items)
        k = self.item_index[scenario, output]
        carried = self.carry[scenario, model % M]
        design = model // M
        limit = (k >= 0) & carried & limits
        keep = np.zeros(len(size), dtype=bool)
        if limit.any():
            group = design * n_items + np.maximum(k, 0)
            bounds = np.zeros(len(size))
            bounds[limit] = self.effective_bounds[k[limit]]
            worst = np.zeros(int(design.max()) * n_items + n_items + 1)
            np.maximum.at(worst, group[limit], size[limit])
            keep |= limit & (size >= slack * near * bounds) & (size >= slack * WORST_SHARE * worst[group])
            worst_of_group = np.flatnonzero(limit & (size == worst[group]))
            _, first = np.unique(group[worst_of_group], return_index=True)  # the first of a tie
            keep[worst_of_group[first]] = True
        objective = self.objective_of[scenario, output] & carried & objective
        if objective.any():
            top = np.zeros(int(design.max()) + 1)
            np.maximum.at(top, design[objective], size[objective])
            keep |= objective & (size >= slack * 0.5 * top[design])
        return np.flatnonzero(keep)

    def _scan_frequency(self, data: LoopData, near: float, K: int) -> FrequencyRows:
        lg = data.loop_gain
        if lg is None:
            return FrequencyRows.empty()
        ok = (data.own.spectral_abscissa < 0) & ((data.free.spectral_abscissa < 0) if data.free is not None else True)
        good = np.flatnonzero(ok)
        if not len(good):
            return FrequencyRows.empty()
        sub = LoopGains(lg.A[good], lg.b[good], lg.c[good], lg.d[good], lg.delay, lg.poles[good], lg.residues[good], lg.scale[good],
                        lg.modal_ok)
        gain_margins = any(item.key.kind.startswith("gain_margin") for item in self.spec.items)
        found = features(sub, phase_crossovers=gain_margins)
        kinds, models, omegas, bounds, limits = [], [], [], [], []

        def add(kind, m, w, b, k):
            kinds.append(np.full(len(m), kind, dtype=object)), models.append(good[m]), omegas.append(w)
            bounds.append(np.full(len(m), b)), limits.append(np.full(len(m), k))

        for k, item in enumerate(self.spec.items):
            kind = item.key.kind
            if kind not in ("Ms", "phase_margin", "delay_margin", "gain_margin_upper", "gain_margin_lower"):
                continue
            b = self.effective_bound(k)
            if kind == "Ms":
                s = 1.0 / np.abs(1.0 + found.peak_L)
                keep = s >= 1.0 + near * (b - 1.0)
                add(kind, found.peak_model[keep], found.peak_omega[keep], b, k)
            elif kind in ("phase_margin", "delay_margin"):
                add(kind, found.cross_model, found.cross_omega, b, k)
            else:
                factor = 1.0 / np.abs(found.phase_L.real)
                side = factor > 1.0 if kind == "gain_margin_upper" else factor < 1.0
                add(kind, found.phase_model[side], found.phase_omega[side], b, k)
        if not kinds:
            return FrequencyRows.empty()
        return FrequencyRows(np.concatenate(kinds), np.concatenate(models).astype(int), np.concatenate(omegas).astype(float),
                             np.concatenate(bounds).astype(float), np.concatenate(limits).astype(int))

    def _pole_rows(self, data: LoopData) -> PoleRows:
        fam, mod, rank, what, bound, limit = [], [], [], [], [], []
        families = [(0, data.own), (1, data.free), (2, data.time)]
        for f, loops in families:
            if loops is None:
                continue
            for m in range(self.M):
                for r in range(POLE_ROWS[f]):
                    fam.append(f), mod.append(m), rank.append(r), what.append("stability"), bound.append(0.0), limit.append(-1)
        for k, item in enumerate(self.spec.items):
            if item.key.kind in ("decay_rate", "damping"):
                for m in range(self.M):
                    for r in range(3 if item.key.kind == "decay_rate" else 6):
                        fam.append(0), mod.append(m), rank.append(r), what.append(item.key.kind), bound.append(self.effective_bound(k))
                        limit.append(k)
        if self.objective == "max_decay_rate":
            for m in range(self.M):
                for r in range(3):
                    fam.append(0), mod.append(m), rank.append(r), what.append("objective"), bound.append(math.nan), limit.append(-1)
        return PoleRows(np.array(fam, dtype=int), np.array(mod, dtype=int), np.array(rank, dtype=int), np.array(what, dtype=object),
                        np.array(bound, dtype=float), np.array(limit, dtype=int))

    # ------------------------------------------------------------------ the integral objective
    def ise(self, z):
        """(ISE, d ISE / d z) of the gust's gap error on the nominal model (exact by Lyapunov equations; the gradient by
        their adjoint: dJ = 2 x^T Q dx + 2 tr(Q dA P) + 2 c^T P dc, A^T Q + Q A + c c^T = 0, A P + P A^T + x x^T = 0)."""
        import scipy.linalg

        gains = self.param.gains(z)
        (A, B, C, D), (dA, dB, dC, _) = _batches([("peak", self.structure, self.loop.loop_parameters)], gains, self.P[:, :1],
                                                 self.loop.loop_parameters)[0]
        gust = next(s for s in self.spec.scenarios if s.name == "gust")
        force = float(gust.values[0][0])
        A, b, c = A[0], B[0][:, 0] * force, C[0][0]
        x = -np.linalg.solve(A, b)
        # In balanced coordinates (A = S A_b S^-1, S diagonal): the Pade cascade's loop matrix spans ~15 decades
        # (|A| ~ 5e15 on the worksheet), where Bartels-Stewart perturbs it into a wrong (even negative) ISE; balanced
        # it agrees with the modal sum and a quadrature to 1e-12 and 3e-6 (measured).
        Ab, (sc, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
        xb, cb = x / sc, c * sc
        Q = scipy.linalg.solve_continuous_lyapunov(Ab.T, -np.outer(cb, cb))
        Pm = scipy.linalg.solve_continuous_lyapunov(Ab, -np.outer(xb, xb))
        value = float(xb @ Q @ xb)
        grad = np.zeros(4)
        for p in range(4):
            dx = -np.linalg.solve(A, dA[0, p] @ x + dB[0, p][:, 0] * force)
            dAb = dA[0, p] * (sc[None, :] / sc[:, None])
            grad[p] = 2 * xb @ Q @ (dx / sc) + 2 * np.trace(Q @ dAb @ Pm) + 2 * cb @ Pm @ (dC[0, p][0] * sc)
        return value, grad @ self.param.jacobian(z)

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, x, rows: RowSet, *, gradient: bool = True):
        """(c, J): every row of ``rows`` at x (c >= 0 where it holds) and its Jacobian in x (None without ``gradient``).
        Tracked peaks and crossovers move to where they are at x (the rows' state)."""
        return self.evaluate_many(np.atleast_2d(np.asarray(x, dtype=float)), [rows], gradient=gradient)[0]

    def evaluate_many(self, X, rowsets: list[RowSet], *, gradient: bool = True) -> list[tuple]:
        """:meth:`evaluate` of design k of X (K, n_x) on rowsets[k], all K in one batched evaluation."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        K = len(X)
        big = rowsets[0] if K == 1 else _stacked(rowsets, self.M)
        data, dgz = self._data(X, big.scales)
        parts = [self._time_values(data, X, big.time, dgz, gradient), self._frequency_values(data, big.frequency, dgz, gradient),
                 self._pole_values(data, X, big.poles, dgz, gradient)]
        # Each design's rows, in its row set's order; the tracked state goes back to its row set.
        out = []
        point = [big.time.peaks.model // self.M, big.frequency.model // self.M, big.poles.model // self.M]
        for k in range(K):
            sel = [np.flatnonzero(p == k) for p in point]
            c = np.concatenate([part[0][s] for part, s in zip(parts, sel)])
            J = np.vstack([part[1][s] for part, s in zip(parts, sel)]) if gradient else None
            if K > 1:
                r = rowsets[k]
                r.time.peaks = Peaks(r.time.peaks.model, r.time.peaks.output, r.time.peaks.scenario, big.time.peaks.tau[sel[0]],
                                     big.time.peaks.value[sel[0]], big.time.peaks.edge[sel[0]])
                r.frequency.omega = big.frequency.omega[sel[1]]
            out.append((c, J))
        return out

    def _time_values(self, data: LoopData, X, rows: TimeRows, dgz, gradient: bool):
        n = len(rows.peaks)
        if n == 0:
            return np.zeros(0), np.zeros((0, self.n_x))
        pk = rows.peaks
        point = pk.model // self.M
        t = pk.tau
        width = np.maximum(0.25 * t, 1e-5)
        ends = self.scenarios.horizons[pk.scenario] - self.shifts[pk.output]
        refined = refine_peaks(data.time, self.scenarios, pk, np.maximum(t - width, 0.0), np.minimum(t + width, ends), iterations=4)
        rows.peaks = refined  # the rows' state: the next evaluation starts where the peaks are now
        y = refined.value
        sign = np.where(y < 0, -1.0, 1.0)
        size = np.abs(y)
        usable = ((data.time.spectral_abscissa < 0) & ~data.time.defective)[pk.model]
        size = np.where(usable, size, 1e6 * np.maximum(1.0, np.nan_to_num(rows.bound, nan=1.0)))
        obj = rows.limit < 0
        scale = np.where(obj, self.objective_scale, rows.bound)
        c = -size / scale
        c = np.where(obj, X[point, min(self.n_z, self.n_x - 1)] + c, 1.0 + c)
        J = np.zeros((n, self.n_x))
        if not gradient:
            return c, J
        G = peak_gradients(data.time, self.scenarios, refined, data.time_Ahat, data.time_dB, data.time_dC, data.time_dD)  # (P, 4)
        Gz = np.einsum("pg,pgz->pz", sign[:, None] * G, dgz[point])
        J[:, : self.n_z] = -Gz / scale[:, None]
        if self.peak_objective:
            J[obj, self.n_z] = 1.0
        return c, J

    def _frequency_values(self, data: LoopData, rows: FrequencyRows, dgz, gradient: bool):
        n = len(rows.kind)
        if n == 0:
            return np.zeros(0), np.zeros((0, self.n_x))
        lg = data.loop_gain
        m, w = rows.model, rows.omega.copy()
        point = m // self.M
        is_ms = rows.kind == "Ms"
        is_cross = np.isin(rows.kind, ("phase_margin", "delay_margin"))
        # Track each feature to where it is now: a few Newton steps from its last frequency, each step held to 20 %.
        for _ in range(6):
            L, L1, L2 = lg.modal(m, w)
            with np.errstate(divide="ignore", invalid="ignore"):
                step = np.where(is_ms, -np.real(np.conj(1 + L) * L1) / (np.abs(L1) ** 2 + np.real(np.conj(1 + L) * L2)),
                                np.where(is_cross, -(np.abs(L) ** 2 - 1) / (2 * np.real(np.conj(L) * L1)), -L.imag / L1.imag))
            step = np.where(np.isfinite(step), np.clip(step, -0.2 * w, 0.2 * w), 0.0)
            w = w + step
            if np.all(np.abs(step) <= 1e-13 * w):
                break
        rows.omega = w
        L, x_, y_, e = lg.exact(m, w)
        G = L / e
        dA, db, dc, dd = data.loop_gain_derivatives
        # dG/dtheta = dc . x + y . dA . x + y . db + dd, per gain (4), then chained to z.
        dA_x = (dA[m] @ x_[:, None, :, None])[..., 0]  # (P, 4, n)
        dG = np.einsum("prn,pn->pr", dc[m], x_) + np.einsum("pi,pri->pr", y_, dA_x + db[m]) + dd[m]
        dL = dG * e[:, None]
        # dL/dw: d/dw c^T (jw - A)^-1 b = -j c^T (jw - A)^-2 b = -j y^T x
        Gw = -1j * np.einsum("pn,pn->p", y_, x_)
        Lw = (Gw - 1j * lg.delay * G) * e
        # Ms: |S| at a stationary frequency.
        S = 1.0 / np.abs(1.0 + L)
        grad_ms = -(S ** 3)[:, None] * np.real(np.conj(1.0 + L)[:, None] * dL)
        # Crossovers: |L| = 1 moves with the design.
        absL = np.abs(L)
        with np.errstate(divide="ignore", invalid="ignore"):
            dmag = np.real(np.conj(L)[:, None] * dL) / absL[:, None]
            dmag_w = np.real(np.conj(L) * Lw) / absL
            dw_cross = -dmag / dmag_w[:, None]
            phi = np.angle(L)
            dphi = np.imag(dL / L[:, None]) + np.imag(Lw / L)[:, None] * dw_cross
            # Phase crossovers: Im L = 0 moves with the design; the factor -1/Re L.
            dw_phase = -np.imag(dL) / np.imag(Lw)[:, None]
            k = -1.0 / L.real
            dk = (np.real(dL) + np.real(Lw)[:, None] * dw_phase) / (L.real ** 2)[:, None]
        pm = math.pi - np.abs(phi)
        dm = ((phi + math.pi) % (2 * math.pi)) / w
        value = np.select([is_ms, rows.kind == "phase_margin", rows.kind == "delay_margin"], [S, pm, dm], np.abs(k))
        grad = np.select([is_ms[:, None], (rows.kind == "phase_margin")[:, None], (rows.kind == "delay_margin")[:, None]],
                         [grad_ms, -np.sign(phi)[:, None] * dphi, dphi / w[:, None] - (dm / w)[:, None] * dw_cross], dk)
        upper = np.isin(rows.kind, ("Ms", "gain_margin_lower"))
        c = np.where(upper, 1.0 - value / rows.bound, value / rows.bound - 1.0)
        c = np.where(np.isfinite(c), c, -1e6)
        J = np.zeros((n, self.n_x))
        if gradient:
            g = np.where(upper[:, None], -grad / rows.bound[:, None], grad / rows.bound[:, None])
            Jz = np.einsum("pg,pgz->pz", np.where(np.isfinite(g), g, 0.0), dgz[point])
            J[:, : self.n_z] = Jz
        return c, J

    def _pole_values(self, data: LoopData, X, rows: PoleRows, dgz, gradient: bool):
        n = len(rows.family)
        if n == 0:
            return np.zeros(0), np.zeros((0, self.n_x))
        families = [(data.own, data.own_dlam), (data.free, data.free_dlam), (data.time, None)]
        c = np.zeros(n)
        J = np.zeros((n, self.n_x))
        w0 = self.bandwidth
        for f, (loops, dlam) in enumerate(families):
            sel = np.flatnonzero(rows.family == f)
            if loops is None or not len(sel):
                continue
            if dlam is None:
                dlam = data.time_dlam
            lam = loops.lam  # (N, n)
            size = lam.shape[1]
            lower = lam.imag < -1e-12 * np.abs(lam)  # a conjugate pair counts once (the one with Im >= 0)
            by_real = np.argsort(np.where(lower, np.inf, -lam.real), axis=1)
            zeta = np.where(lower, np.inf, -lam.real / np.maximum(np.abs(lam), 1e-300))
            by_damping = np.argsort(zeta, axis=1)
            m, r, what = rows.model[sel], np.minimum(rows.rank[sel], size - 1), rows.what[sel]
            point = m // self.M
            damp = what == "damping"
            i = np.where(damp, by_damping[m, r], by_real[m, r])
            lk = lam[m, i]
            dl = dlam[m, :, i]  # (q, 4): d lambda / d gains
            bound = rows.bound[sel]
            with np.errstate(divide="ignore", invalid="ignore"):
                a = np.abs(lk)
                zeta_k = -lk.real / a
                # d zeta = -d Re / |l| + Re (Re d Re + Im d Im) / |l|^3, zeta = -Re(l) / |l|
                g_damp = (-np.real(dl) / a[:, None] + lk.real[:, None] * (lk.real[:, None] * np.real(dl) + lk.imag[:, None] * np.imag(dl))
                          / (a ** 3)[:, None]) / bound[:, None]
                alpha = X[point, self.n_z] if self.objective == "max_decay_rate" else 0.0
                value = np.select([what == "stability", what == "decay_rate", damp],
                                  [-lk.real / w0 - STABILITY_MARGIN, -lk.real / bound - 1.0, zeta_k / bound - 1.0], -lk.real / w0 - alpha)
                grad = np.select([(what == "stability")[:, None], (what == "decay_rate")[:, None], damp[:, None]],
                                 [-np.real(dl) / w0, -np.real(dl) / bound[:, None], g_damp], -np.real(dl) / w0)
            c[sel] = value
            if gradient:
                J[sel, : self.n_z] = np.einsum("pg,pgz->pz", grad, dgz[point])
                if self.objective == "max_decay_rate":
                    J[sel[what == "objective"], self.n_z] = -1.0
        return c, J


@dataclass(frozen=True)
class Screen:
    """Many designs evaluated at once on a coarse delay model and a coarse scan: each design's largest normalized
    violation over its limits and models (inf where a model is unstable), its objective estimate, and whether every
    model is stable. The samples under-read a peak by at most a few per cent: good enough to rank starts, never to
    judge a design (the check does that)."""

    z: np.ndarray  # (D, n_z)
    violation: np.ndarray  # (D,)
    objective: np.ndarray  # (D,)
    stable: np.ndarray  # (D,)
    abscissa: np.ndarray  # (D,) the largest spectral abscissa over the models and the families (own, delay-free)


def screen_designs(rows: Rows, Z: np.ndarray, *, order: int = 6) -> Screen:
    """:class:`Screen` of the designs ``Z`` (D, n_z): one batched evaluation of every model of every design."""
    from ..analysis.check import time_structure
    from ..analysis.frequency import margins
    from ..model.closed_loop import loop_matrices

    Z = np.atleast_2d(np.asarray(Z, dtype=float))
    D, M = len(Z), rows.M
    gains = np.stack([rows.param.gains(z) for z in Z])  # (D, 4)
    G = np.repeat(gains.T, M, axis=1)  # (4, D*M): design-major
    P = np.tile(rows.P, (1, D))
    loop = rows.loop

    def batch(kind, structure):
        return loop_matrices(kind, structure, G, P, loop.loop_parameters)

    own = batch("closed", loop.structure)[0]
    abscissa = np.linalg.eigvals(own).real.max(axis=1)
    if loop.delay > 0 and not rows.spec.closed_form:
        free = batch("closed", loop.without_delay.structure)[0]
        abscissa = np.maximum(abscissa, np.linalg.eigvals(free).real.max(axis=1))
    stable_loop = abscissa < 0
    violation = np.full(D * M, -np.inf)
    objective = np.zeros(D * M)
    items = rows.spec.items
    # Time peaks on the samples of a coarse scan.
    A, B, C, Dm = batch("peak", time_structure(loop, order))
    # The time model's eigendecomposition only where the problem's model and the delay-free loop are stable (the others
    # are out whatever it says), balanced as the whole screen's batch would be (each loop's balancing is its own).
    stable = np.flatnonzero(stable_loop)
    ok = np.zeros(D * M, dtype=bool)
    if len(stable):
        scale = balancing_batch(np.where(np.all(np.isfinite(A[stable]), axis=(1, 2))[:, None, None], A[stable], 0.0)) \
            if D * M > 64 else None
        loops = ModalLoops.of(A[stable], B[stable], C[stable], Dm[stable], scale)
        usable = (loops.spectral_abscissa < 0) & ~loops.defective
        ok[stable[usable]] = True
    if ok.any() and rows.has_time_rows:
        good = np.flatnonzero(ok)
        sub = loops.subset(np.flatnonzero(usable))
        S = rows.scenarios
        outputs = list(range(len(rows.kinds)))
        # A fixed coarse grid (log-spaced from 10 us, and uniform): the designs of a screen span decades of bandwidth,
        # and a grid fine enough for the fastest of them is wasted on the rest.
        end = float(S.horizons.max())
        tau = np.unique(np.concatenate([[0.0], np.geomspace(1e-5, end, 120), np.linspace(0.0, end, 40), S.breakpoints, S.horizons]))
        Y = sampled_maxima(sub, S, outputs, tau, S.horizons[:, None] - rows.shifts[None, :])  # (S, M', q)
        dm = good % M
        for s, o in zip(*np.nonzero(rows.item_index >= 0)):
            carried = rows.carry[s, dm]
            v = np.where(carried, Y[s, :, o] / rows.effective_bound(int(rows.item_index[s, o])) - 1.0, -np.inf)
            violation[good] = np.maximum(violation[good], v)
        for s, o in zip(*np.nonzero(rows.objective_of)):
            objective[good] = np.maximum(objective[good], np.where(rows.carry[s, dm], Y[s, :, o], 0.0))
    # Frequency figures with the exact delay.
    fkinds = [(k, item) for k, item in enumerate(items) if item.key.kind in ("Ms", "phase_margin", "delay_margin",
                                                                            "gain_margin_upper", "gain_margin_lower")]
    if fkinds and ok.any():
        AL, BL, CL, DL = batch("loop_gain", loop.without_delay.structure)
        good = np.flatnonzero(ok)
        lg = LoopGains.of(AL[good], BL[good][:, :, 2], -CL[good][:, 0, :], -DL[good][:, 0, 2], loop.delay)
        gain_margins = any(item.key.kind.startswith("gain_margin") for _, item in fkinds)
        figures = margins(features(lg, coarse=5.0, phase_crossovers=gain_margins), len(good))
        for k, item in fkinds:
            b = rows.effective_bound(k)
            v = figures[item.key.kind]
            with np.errstate(divide="ignore", invalid="ignore"):
                viol = v / b - 1.0 if item.sense == "upper" else np.where(v > 0, b / v - 1.0, np.inf)
            violation[good] = np.maximum(violation[good], np.nan_to_num(viol, nan=np.inf))
    violation = np.where(ok, violation, np.inf)
    per_design = violation.reshape(D, M).max(axis=1)
    obj = objective.reshape(D, M).max(axis=1)
    return Screen(Z, per_design, obj, ok.reshape(D, M).all(axis=1), abscissa.reshape(D, M).max(axis=1))
