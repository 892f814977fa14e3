"""The sampled-data loop analysed exactly at the sample instants, and between them by a fine simulation of the hybrid loop.

* stability from the discrete closed loop's eigenvalues (|z| < 1);
* Ms, gain, phase and delay margins from the discrete frequency response
  L(e^{jwT}) on (0, pi/T], every crossing refined by root finding
  (:func:`~maglev_opt.analysis.robustness.discrete_margins`, next to the continuous ``margins``);
* responses by stepping the digital controller against the exact discrete
  analog side (with saturation and anti-windup when the law has them);
* between the samples, the analog side re-propagated on a grid ``substeps``
  times finer from the same commands.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..linalg import expm_balanced
from ..model.sampled import SAMPLED_OUTPUT_NAMES, ControlLaw, SampledLoop
from .responses import Scenario


@dataclass(frozen=True)
class SampledResponse:
    """A scenario on the sampled loop: outputs at t_k^- and what the controller did at every sample."""

    t: np.ndarray
    y: np.ndarray  # (N+1, 4) outputs as SAMPLED_OUTPUT_NAMES
    measurements: np.ndarray  # (N+1, 3)
    commands: np.ndarray  # (N+1, held) the held commands computed at t_k: coil and sc, or the voltage
    x3: np.ndarray  # (N+1,) integrator state before the step at t_k
    analog: np.ndarray  # (N+1, n) analog state at t_k
    inputs: np.ndarray  # (N+1, 2) scenario inputs at t_k
    slopes: np.ndarray  # (N, 2)
    # Nonlinear runs only: the time the air gap closed (the magnet touched the rail), where the run stops; None if never.
    contact_time: float | None = None
    names: tuple[str, ...] = SAMPLED_OUTPUT_NAMES  # the loop's outputs (a normal-conducting magnet's have its voltage)
    # the second of the law's commands at t_k (the hybrid's superconducting command, a chopper's current command), and
    # the commands are the held ones (the coil and superconducting commands, or the voltage)
    second: np.ndarray | None = None
    # a normal-conducting magnet's: the outputs just after each period's new command (its voltage and current rate jump
    # there), (N, outputs); None for the hybrid magnet, whose outputs the samples see
    right: np.ndarray | None = None

    def output(self, name: str) -> np.ndarray:
        return self.y[:, self.names.index(name)]

    def peak(self, name: str) -> tuple[float, float]:
        """(time, |value|) of the largest sample (or of the largest right limit after a new command, where there are
        those: its period's start)."""
        series = np.abs(self.output(name))
        k = int(np.argmax(series))
        if self.right is not None and len(self.right):
            after = np.abs(self.right[:, self.names.index(name)])
            j = int(np.argmax(after))
            if after[j] > series[k]:
                return float(self.t[j]), float(after[j])
        return float(self.t[k]), float(series[k])


def scenario_samples(scenario: Scenario, period: float, horizon: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_k, w(t_k), slope over [t_k, t_k+1)); exact when every breakpoint of the scenario is a sample instant."""
    horizon = scenario.horizon if horizon is None else horizon
    steps = int(round(horizon / period))
    for b in scenario.times:
        if b <= horizon and abs(b / period - round(b / period)) > 1e-6:
            raise ValueError(f"scenario {scenario.name!r} has a breakpoint at {b} s between samples of {period} s")
    t = period * np.arange(steps + 1)
    values = np.asarray(scenario.values, dtype=float)
    w = np.column_stack([np.interp(t, scenario.times, values[:, j]) for j in range(values.shape[1])])  # = input_at(t_k)
    # each period's slope is its scenario segment's own (not a difference of samples, which carries rounding)
    times = np.asarray(scenario.times, dtype=float)
    seg_slopes = np.diff(values, axis=0) / np.diff(times)[:, None]
    seg = np.clip(np.searchsorted(times, t[:-1] + period / 2) - 1, 0, len(seg_slopes) - 1)
    slopes = np.where((t[:-1] + period / 2 < times[-1])[:, None], seg_slopes[seg], 0.0)
    return t, w, slopes


def simulate_sampled(loop: SampledLoop, law: ControlLaw, scenario: Scenario, *, horizon: float | None = None, step=None,
                     nonlinear: bool = False) -> SampledResponse:
    """The hybrid loop from rest, one sample at a time: measure at t_k^-, step the controller, hold, advance.

    ``step(x3, measurements) -> (x3_next, coil, sc)`` defaults to ``law.step``; the C step is passed here to
    run in the same loop. ``loop`` may also be a :class:`~maglev_opt.model.sampled.ChannelLoops` (the modal
    controller's channels side by side, linear magnet) with ``step`` from its ``module_step``. With ``nonlinear`` the magnet's force is K (I0 + Ic)^2 / z^2 instead of its
    linearization (physics mode, with the operating point): between samples the analog side is then
    integrated by DOP853 with the held commands, split at the transport delay's fraction, the force's
    departure from its linearization entering where the gust Fd does. Otherwise the exact discrete model
    advances it.
    """
    step = law.step if step is None else step
    t, w, slopes = scenario_samples(scenario, loop.period, horizon)
    if nonlinear and (loop.plant.magnet_constant is None or not loop.model.structure.stiffness_on_gap):
        raise ValueError("the nonlinear magnet needs the operating point (plant.nominal_gap) and physics mode")
    if nonlinear and loop.model.structure.normal_conducting:
        raise ValueError("the sampled loop's nonlinear magnet is the hybrid's K (I0 + Ic)^2 / z^2: a normal-conducting magnet's "
                         "circuit is integrated by the vehicle stage's nonlinear module")
    advance = _nonlinear_advance(loop, w, slopes) if nonlinear else None
    N = len(t) - 1
    n, lag = loop.n_analog, loop.hold_lag
    x = np.zeros(n)
    x3 = np.zeros(loop.controller_states)
    buffer = [np.zeros(loop.n_commands) for _ in range(lag + 1)]  # buffer[i] = c_{k-1-i}
    ys, ms, cs, x3s, xs = (np.empty((N + 1, loop.n_outputs)), np.empty((N + 1, loop.n_measurements)),
                           np.empty((N + 1, loop.n_commands)), np.empty((N + 1, *loop.controller_states)), np.empty((N + 1, n)))
    seconds = np.empty((N + 1, loop.n_commands // loop.n_held))
    nh, names = loop.n_held, loop.output_names
    rights = np.empty((N, loop.n_outputs)) if "voltage" in names else None  # a normal-conducting magnet's jumps
    for k in range(N + 1):
        held = buffer[-1]
        meas, y = loop.measure(x, held, w[k]), loop.outputs(x, held, w[k])
        if nonlinear:
            extra = loop.force_correction(x, held, w[k]) / loop.plant.mass
            y[3] += extra
            if not loop.model.structure.sensor_filter:
                meas[2] += extra  # an ideal accelerometer reads the nonlinear acceleration
        ys[k], ms[k], x3s[k], xs[k] = y, meas, x3, x
        x3_next, first, second = step(x3, meas)
        # the held commands of each channel in turn: (coil, sc), or a chopper's voltage (its current command is not held)
        c = np.column_stack([first, second])[:, :nh].ravel().astype(float)
        cs[k], seconds[k] = c, np.ravel(second)
        if k < N:
            late = c if lag == 0 else buffer[lag - 1]
            if rights is not None:
                rights[k] = loop.right_limit(x, held, late, w[k], slopes[k])
            try:
                x = advance(x, held, late, k) if nonlinear else loop.advance(x, held, late, w[k], slopes[k])
            except GapContact as contact:
                # The magnet touched the rail: a failure as data. The run ends there (the force law is singular at z = 0).
                end = k + 1
                return SampledResponse(t[:end], ys[:end], ms[:end], cs[:end], x3s[:end], xs[:end], w[:end], slopes[:k],
                                       contact_time=float(t[k] + contact.after), names=names, second=seconds[:end],
                                       right=None if rights is None else rights[:end])
            buffer = [c] + buffer[:-1]
            x3 = np.asarray(x3_next, dtype=float)
    return SampledResponse(t, ys, ms, cs, x3s, xs, w, slopes, names=names, second=seconds, right=rights)


class GapContact(Exception):
    """The nonlinear magnet's air gap closed ``after`` seconds into a period."""

    def __init__(self, after: float):
        super().__init__(f"air gap closed {after:.3g} s into the period")
        self.after = after


def _nonlinear_advance(loop: SampledLoop, w: np.ndarray, slopes: np.ndarray, rtol: float = 1e-10):
    """One period of the analog side with the nonlinear magnet: ``advance(x, early, late, k)``."""
    import scipy.integrate

    force_column = loop.B[:, 2]  # how a force [N] enters the analog side (the gust's column)

    def rhs(tau, x, held, k):
        wk = w[k] + slopes[k] * tau
        return loop.A @ x + loop.B @ np.concatenate([held, wk]) + force_column * loop.force_correction(x, held, wk)

    def air_gap(tau, x, held, k):  # z = z0 - (x - g): zero when the magnet touches the rail
        return loop.plant.gap - (x[0] - (w[k] + slopes[k] * tau)[1])

    air_gap.terminal, air_gap.direction = True, -1

    def advance(x, early, late, k):
        for held, t0, t1 in ((early, 0.0, loop.split), (late, loop.split, loop.period)):
            if t1 > t0:
                sol = scipy.integrate.solve_ivp(rhs, (t0, t1), x, method="DOP853", rtol=rtol, atol=1e-14, args=(held, k),
                                                events=air_gap)
                if sol.status == 1 or not sol.success:  # contact, or the integration broke down on the way to it
                    raise GapContact(float(sol.t[-1]))
                x = sol.y[:, -1]
        return x

    return advance


@dataclass(frozen=True)
class InterSample:
    """The fine re-simulation of a sampled response: how far the analog signals go between the samples."""

    substeps: int
    sample_mismatch: float  # max relative difference of the fine run at the sample instants from the discrete model
    peak_gap_samples: float
    peak_gap_fine: float
    peak_coil_samples: float
    peak_coil_fine: float

    @property
    def gap_excess(self) -> float:
        """Relative amount by which the gap error between samples exceeds its largest sample."""
        return self.peak_gap_fine / self.peak_gap_samples - 1.0

    def to_dict(self) -> dict:
        return {"substeps": self.substeps, "sample_mismatch": self.sample_mismatch,
                "peak_gap_samples": self.peak_gap_samples, "peak_gap_fine": self.peak_gap_fine,
                "peak_coil_samples": self.peak_coil_samples, "peak_coil_fine": self.peak_coil_fine,
                "gap_excess": self.gap_excess}


def inter_sample(loop: SampledLoop, response: SampledResponse, substeps: int = 16) -> InterSample:
    """Re-propagate the analog side ``substeps`` times per period from the same commands.

    Each period starts from the discrete model's state at its sample (the open-loop magnet is unstable, so a
    run that never re-anchors would amplify rounding by exp(w_OL t)); the state the fine run reaches at the
    period's end is compared with the discrete model's next sample. The split of a fractional transport delay
    is reproduced exactly when it is a multiple of T/substeps; else the fine grid places it at the nearest
    fine step and the mismatch shows it.
    """
    h = loop.period / substeps
    n, nh = loop.n_analog, loop.n_held
    nu = nh + 2  # the held commands, then the scenario inputs (Fd, g), whose slopes ride in the last two states
    aug = np.zeros((n + nu + 2, n + nu + 2))
    aug[:n, :n], aug[:n, n:n + nu], aug[n + nh:n + nu, n + nu:] = loop.A, loop.B, np.eye(2)
    E = expm_balanced(aug * h)
    split_at = int(round(loop.split / h))
    lag = loop.hold_lag
    commands = response.commands
    mismatch, gap_fine, coil_fine = 0.0, 0.0, 0.0
    scale = np.maximum(np.max(np.abs(response.analog), axis=0), 1e-300)
    for k in range(len(response.t) - 1):
        early = commands[k - 1 - lag] if k - 1 - lag >= 0 else np.zeros(nh)
        late = commands[k - lag] if k - lag >= 0 else np.zeros(nh)
        x = response.analog[k]
        for j in range(substeps):
            held = early if j < split_at else late
            w = response.inputs[k] + response.slopes[k] * (j * h)
            y = loop.outputs(x, held, w)
            gap_fine, coil_fine = max(gap_fine, abs(y[0])), max(coil_fine, abs(y[1]))
            x = (E @ np.concatenate([x, held, w, response.slopes[k]]))[:n]
        mismatch = max(mismatch, float(np.max(np.abs(x - response.analog[k + 1]) / scale)))
    return InterSample(substeps, mismatch, response.peak("gap_error")[1], max(gap_fine, response.peak("gap_error")[1]),
                       response.peak("coil_ampere_turns")[1], max(coil_fine, response.peak("coil_ampere_turns")[1]))


#: Samples whose outputs come from one block start in :func:`linear_sampled_outputs`.
LINEAR_BLOCK = 64


@functools.lru_cache(maxsize=64)
def _segment_inputs(scenario: Scenario, period: float, horizon: float | None):
    """What :func:`linear_sampled_outputs` needs of :func:`scenario_samples`: (samples, resets, w and slope at 0 and at
    each reset). The resets are the first samples of the segments of constant slope; cached, because a check runs the
    same scenarios at one rate on every model of its set, and the samples are O(horizon / period) to make."""
    t, w, slopes = scenario_samples(scenario, period, horizon)
    m = w.shape[1]
    starts = np.nonzero(np.any(slopes[1:] != slopes[:-1], axis=1))[0] + 1
    resets = tuple(int(k) for k in starts if 1 <= k < len(slopes))
    first = np.concatenate([w[0], slopes[0] if len(slopes) else np.zeros(m)])
    at_resets = {k: np.concatenate([w[k], slopes[k]]) for k in resets}
    return len(t), resets, first, at_resets


def linear_sampled_outputs(loop: SampledLoop, law: ControlLaw, scenario: Scenario, horizon: float | None = None) -> np.ndarray:
    """Outputs at t_k^- of the unsaturated loop, from its closed-loop matrices alone (:class:`LinearOutputs`).

    The same numbers as :func:`simulate_sampled` with ``law.linear()`` (tested), without stepping the
    controller in Python: the scenario inputs ride in the state, [z, w, s] -> [A z + Bw w + Bs s, w + T s, s].
    """
    return LinearOutputs(loop, law).of(scenario, horizon)


def ramp_step_matrix(loop: SampledLoop, law: ControlLaw) -> np.ndarray:
    """One sample period of the linear closed loop with its inputs (w, their slopes) as states: z = (x, w, slope),
    z_{k+1} = E z_k, the inputs ramping at their slopes (the piecewise-linear scenarios are exact on it)."""
    cl = loop.closed_loop(law)
    Bs = loop.closed_loop_slopes(law)
    N, m = cl.A.shape[0], 2
    E = np.zeros((N + 2 * m, N + 2 * m))
    E[:N, :N], E[:N, N:N + m], E[:N, N + m:] = cl.A, cl.B, Bs
    E[N:N + m, N:N + m] = np.eye(m)
    E[N:N + m, N + m:] = loop.period * np.eye(m)
    E[N + m:, N + m:] = np.eye(m)
    return E


class LinearOutputs:
    """:func:`linear_sampled_outputs` of one loop and law, built once for every scenario run on them.

    y_{k+j} = [C D 0] E^j x_k for j = 1..BLOCK: the output rows' powers, one (4 BLOCK, dim) matrix, applied to the
    states at every block's start in one product; the states inside a block are never formed (stacking E^j x_k was a
    (BLOCK, dim, dim) product a block, most of the sample-rate sweep). The outputs differ from stepping sample by
    sample by rounding only (tested; E^BLOCK is the repeated product, as accurate as stepping, where binary powering
    lost a digit on the lightly damped 1 kHz loop).
    """

    def __init__(self, loop: SampledLoop, law: ControlLaw, right_limits: bool = False):
        cl = loop.closed_loop(law)
        E = ramp_step_matrix(loop, law)
        N, m = cl.A.shape[0], 2
        out_rows = np.zeros((cl.C.shape[0], N + 2 * m))
        out_rows[:, :N], out_rows[:, N:N + m] = cl.C, cl.D
        if right_limits:
            # the outputs just after each period's new command, beside those at t_k^- (SampledLoop.right_limit_rows):
            # columns n_outputs.. of every row of ``of``
            out_rows = np.vstack([out_rows, loop.right_limit_rows(law)])
        rows = np.empty((LINEAR_BLOCK, *out_rows.shape))
        rows[0] = out_rows @ E
        block = E
        for j in range(1, LINEAR_BLOCK):
            rows[j] = rows[j - 1] @ E
            block = E @ block
        self.period, self.N, self.E, self.out_rows, self.block = loop.period, N, E, out_rows, block
        self.rows = rows.reshape(-1, N + 2 * m)

    def of(self, scenario: Scenario, horizon: float | None = None) -> np.ndarray:
        """(samples, outputs) at t_k^- of ``scenario`` from rest, up to ``horizon`` (default: the scenario's); built with
        ``right_limits``, each row then goes on with the outputs just after that period's new command."""
        try:
            samples, resets, first, at_resets = _segment_inputs(scenario, self.period, horizon)
        except TypeError:  # a scenario built with unhashable values (lists): the same, uncached
            samples, resets, first, at_resets = _segment_inputs.__wrapped__(scenario, self.period, horizon)
        E, N = self.E, self.N
        y = np.empty((samples, self.out_rows.shape[0]))
        x = np.concatenate([np.zeros(N), first])
        y[0] = self.out_rows @ x
        # at the first sample of a segment (a scenario breakpoint: scenario_samples checked they are samples) the
        # scenario's exact value and the segment's slope replace the propagated ones; the stretches between are independent
        for start, last in zip([0, *resets], [*resets, samples - 1]):  # samples start+1..last come from x_start
            count = last - start
            if count <= 0:
                continue
            blocks = -(-count // LINEAR_BLOCK)
            # block starts x_{start + i BLOCK} = E^(i BLOCK) x_start, by doubling: log2(blocks) products, not a Python loop
            starts = np.empty((blocks, x.size))
            starts[0] = x
            filled, jump = 1, self.block
            while filled < blocks:
                take = min(filled, blocks - filled)
                starts[filled:filled + take] = starts[:take] @ jump.T
                filled += take
                if filled < blocks:
                    jump = jump @ jump
            y[start + 1:last + 1] = (starts @ self.rows.T).reshape(blocks * LINEAR_BLOCK, -1)[:count]
            if last in at_resets:
                x = starts[-1]
                for _ in range(count - (blocks - 1) * LINEAR_BLOCK):
                    x = E @ x
                x[N:] = at_resets[last]
                y[last] = self.out_rows @ x
        return y
