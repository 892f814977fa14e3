"""The controller as data: its channels (what each loop measures, drives and closes), the vehicle modes a channel's
tuning takes into its model set, and a design's gains per channel.

These are the types the design, analysis and certificate layers consume; the vehicle package builds them from a
problem's layout (:func:`maglev_opt.vehicle.channel_set`, :func:`maglev_opt.vehicle.tuning_modes`).

A channel runs the one loop's controller (gains Ka, Kv, Ki, Kf) on module combinations of the gaps (its ``rows``) and
allocates its ampere-turn command back to the modules along the same rows. The decentralized controller is one
channel (``module``, rows the identity); the modal one has a channel per actuated rigid-body mode (README,
"Controller structure"; :mod:`maglev_opt.vehicle._channels`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from .magnet import OperatingPoint

__all__ = ["GAIN_NAMES", "Channel", "Controller", "TuningMode", "channel_plant", "lead_channel"]


@dataclass(frozen=True)
class TuningMode:
    """One vehicle mode as the tuner's model set takes it (see :func:`maglev_opt.model.uncertainty.model_set`)."""

    name: str
    mass_factor: float  # the mode's mass per module over the module's share
    passive_stiffness: float  # the fringing-field spring across the rails, as a fraction of Kz
    load_scale: float  # the vertical gust on the car as this mode's loop feels it, per unit of the problem's gust (0: none)
    scenarios: tuple[str, ...]  # the tuner's scenarios that reach this mode as they are (the gust, in heave)


GAIN_NAMES = ("Ka", "Kv", "Ki", "Kf")


@dataclass(frozen=True)
class Channel:
    """One loop of the controller: the module combinations it measures and drives, and the plant it closes."""

    name: str  # "module" (every module's own loop) or the rigid-body mode (heave, sway, pitch, yaw)
    rows: np.ndarray  # (k, n_modules) unit module combinations, one loop with the channel's gains on each
    plant: OperatingPoint  # the loop one row closes: the problem's plant as this channel's modules see it
    mode: TuningMode | None = None  # a modal channel's mode as the tuner's model set takes it
    vehicle_modes: tuple[TuningMode, ...] = ()  # modes a shared design must also hold (the module channel, physics mode)

    @property
    def per_module(self) -> bool:
        """Whether each row is one module's own gap (the channel closes every module's own loop)."""
        return bool(np.all(np.isclose(np.abs(self.rows).max(axis=1), 1.0)) and np.all(np.count_nonzero(self.rows, axis=1) == 1))

    def row_names(self) -> tuple[str, ...]:
        """A name per row: the channel's own for one row; the module's number (1-based) for a per-module channel."""
        if self.rows.shape[0] == 1:
            return (self.name,)
        if self.per_module:
            return tuple(str(int(np.flatnonzero(r)[0]) + 1) for r in self.rows)
        return tuple(f"{self.name}_{i + 1}" for i in range(self.rows.shape[0]))

    @property
    def tuner_options(self) -> dict:
        """Keywords of :class:`~maglev_opt.design.tuning.Tuner` that pose this channel's NLP."""
        return {"channel": self.mode, "vehicle_modes": self.vehicle_modes}

    def to_dict(self) -> dict:
        plant = {"mass": self.plant.mass, "stiffness": self.plant.stiffness, "current_gain": self.plant.current_gain}
        if self.mode is None:
            return {"name": self.name, "rows": [[float(v) for v in r] for r in self.rows], "plant": plant}
        return {"name": self.name, "row": [float(v) for v in self.rows[0]], "mass_factor": self.mode.mass_factor,
                "passive_stiffness": self.mode.passive_stiffness, "load_scale": self.mode.load_scale, "plant": plant}


@dataclass(frozen=True)
class Controller:
    """The problem's controller: its channels and, once a design is chosen, one [Ka, Kv, Ki, Kf] per channel (SI).

    ``structure`` names how :func:`channel_set` built the channels (``decentralized`` or ``modal``): a label for
    people and for the JSON, never a switch. ``design`` says where the gains came from (analytic, tuned, a file).
    """

    structure: str
    channels: tuple[Channel, ...]
    gains: tuple[tuple[float, float, float, float], ...] | None = None
    design: str = ""
    notes: tuple[str, ...] = field(default=(), compare=False)

    def with_gains(self, gains, design: str) -> Controller:
        """The same channels with ``gains``: one [Ka, Kv, Ki, Kf] per channel, in channel order."""
        rows = tuple(tuple(float(g) for g in row) for row in gains)
        if len(rows) != len(self.channels) or any(len(r) != 4 for r in rows):
            raise ValueError(f"a design of this controller needs one [Ka, Kv, Ki, Kf] per channel "
                             f"({', '.join(self.names)}): got {[len(r) for r in rows]}")
        return dataclasses.replace(self, gains=rows, design=design)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.channels)

    @property
    def lead(self) -> int:
        """Index of the channel whose numbers stand for the design at the top level of a report: heave (the loop
        the gust and the uniform guideway reach, the one the worksheet designs), else the first."""
        return lead_channel(self.channels)

    @property
    def measurement(self) -> np.ndarray:
        """(loops, n_modules): every channel's rows stacked; its transpose is the allocation of the commands."""
        return np.vstack([c.rows for c in self.channels])

    @property
    def loop_gains(self) -> list[list[float]]:
        """[Ka, Kv, Ki, Kf] of every row of :attr:`measurement` (a channel's gains on each of its rows)."""
        self._require_gains()
        return [list(g) for c, g in zip(self.channels, self.gains) for _ in range(c.rows.shape[0])]

    @property
    def loop_names(self) -> tuple[str, ...]:
        """A name per row of :attr:`measurement` (:meth:`Channel.row_names`): the controller states' suffixes."""
        return tuple(n for c in self.channels for n in c.row_names())

    def drives_force_free(self, axis_rows: np.ndarray) -> bool:
        """Whether some loop acts on module combinations whose forces cancel on the body (J^T w = 0): they then carry
        integrators that no body motion corrects (the decentralized controller's marginal modes)."""
        W = self.measurement
        return np.linalg.matrix_rank(W) > np.linalg.matrix_rank(W @ axis_rows)

    def gains_dict(self) -> dict:
        """The gains as JSON: ``{Ka, Kv, Ki, Kf}`` for a controller of one channel, else ``{channel: {Ka, ...}}``."""
        self._require_gains()
        named = {c.name: dict(zip(GAIN_NAMES, g)) for c, g in zip(self.channels, self.gains)}
        return next(iter(named.values())) if len(named) == 1 else named

    def _require_gains(self) -> None:
        if self.gains is None:
            raise ValueError("the controller has no gains yet: choose a design (maglev_opt.jobs.designs.resolve_design)")

    def to_dict(self) -> dict:
        return {"structure": self.structure, "design": self.design, "channels": [c.to_dict() for c in self.channels],
                "gains": None if self.gains is None else {c.name: dict(zip(GAIN_NAMES, g)) for c, g in zip(self.channels, self.gains)}}


def channel_plant(plant: OperatingPoint, mode: TuningMode) -> OperatingPoint:
    """The nominal model of :func:`~maglev_opt.model.uncertainty.mode_models` as an operating point (the tuner's convention)."""
    g = mode.load_scale if mode.load_scale > 0 else 1.0
    return OperatingPoint(plant.mass * mode.mass_factor / g, plant.stiffness * (1.0 - mode.passive_stiffness) / g,
                          plant.current_gain / g, plant.derivation)


def lead_channel(channels) -> int:
    """Index of the channel whose numbers stand for a design at the top level: heave, else the first."""
    return next((i for i, ch in enumerate(channels) if ch.name == "heave"), 0)
