"""The plant's uncertainty box and the model set drawn from it: one object for tune, certify and sweep.

The box is factor intervals on the nominal mass, stiffness Kz, current gain KIc
and coil time constant; the parser guarantees that every interval contains 1
(the nominal plant), so the box of ``certify`` and the models of ``tune`` are
one set. The tuner's models are :func:`model_set`: the nominal plant first,
then every corner of the box's (mass, Kz, KIc) projection. The coil-lag
tolerance is certified over the whole box but not tuned against (the tuner's
rows take the nominal coil lag), which the README states.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["BOX_PARAMETERS", "ModelSet", "PlantModel", "UncertaintyBox", "model_set"]

#: Uncertain quantities, each as a factor interval on its nominal value.
BOX_PARAMETERS = ("mass", "stiffness", "current_gain", "coil_time_constant")


@dataclass(frozen=True)
class UncertaintyBox:
    """Factor intervals on the nominal mass, stiffness Kz, current gain KIc and coil time constant.

    Attributes
    ----------
    mass, stiffness, current_gain, coil_time_constant : tuple of float
        ``(low, high)`` factors on the nominal value (1.0 is nominal).
    """

    mass: tuple[float, float] = (1.0, 1.0)
    stiffness: tuple[float, float] = (1.0, 1.0)
    current_gain: tuple[float, float] = (1.0, 1.0)
    coil_time_constant: tuple[float, float] = (1.0, 1.0)

    @classmethod
    def from_uncertainty(cls, uncertainty, *, coil_lag: bool) -> UncertaintyBox:
        """The box of a problem's [uncertainty] section (the coil lag only if the loop has one).

        Parameters
        ----------
        uncertainty : maglev_opt.schema.tune.Uncertainty
            The parsed section.
        coil_lag : bool
            Whether the loop has a coil lag.

        Returns
        -------
        UncertaintyBox
        """
        lo, hi = sorted((uncertainty.mass_min, uncertainty.mass_max))
        tau = uncertainty.coil_time_constant if coil_lag else 0.0
        return cls((lo, hi), (1.0 - uncertainty.stiffness, 1.0 + uncertainty.stiffness),
                   (1.0 - uncertainty.current_gain, 1.0 + uncertainty.current_gain), (1.0 - tau, 1.0 + tau))

    @property
    def intervals(self) -> tuple[tuple[float, float], ...]:
        """tuple: the four intervals in :data:`BOX_PARAMETERS` order."""
        return tuple(getattr(self, name) for name in BOX_PARAMETERS)

    @property
    def degenerate(self) -> bool:
        """bool: every interval is a single point."""
        return all(lo == hi for lo, hi in self.intervals)

    def scaled(self, s: float) -> UncertaintyBox:
        """The box scaled by ``s`` about its centre (nested: larger s, larger box).

        Parameters
        ----------
        s : float
            Scale (1 is this box).

        Returns
        -------
        UncertaintyBox
        """
        out = []
        for lo, hi in self.intervals:
            c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
            out.append((c - s * h, c + s * h))
        return UncertaintyBox(*out)

    def max_scale(self, cap: float = 10.0) -> float:
        """Largest scale worth searching: every factor stays >= 5 % of its centre.

        Parameters
        ----------
        cap : float, optional
            Upper limit.

        Returns
        -------
        float
        """
        s = cap
        for lo, hi in self.intervals:
            c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
            if h > 0:
                s = min(s, 0.95 * c / h)
        return s

    def corners(self) -> list[tuple[float, ...]]:
        """Every corner (duplicates of degenerate intervals removed).

        Returns
        -------
        list of tuple
            Factor tuples in :data:`BOX_PARAMETERS` order.
        """
        return list(itertools.product(*[sorted(set(iv)) for iv in self.intervals]))

    def sample(self, count: int, seed: int = 0) -> list[tuple[float, ...]]:
        """Uniform random points of the box (seeded, reproducible).

        Parameters
        ----------
        count : int
            Number of points.
        seed : int, optional
            Random seed.

        Returns
        -------
        list of tuple
        """
        rng = np.random.default_rng(seed)
        lo = np.array([iv[0] for iv in self.intervals])
        hi = np.array([iv[1] for iv in self.intervals])
        return [tuple(lo + rng.uniform(size=4) * (hi - lo)) for _ in range(count)]

    def to_dict(self, nominal: dict | None = None) -> dict:
        """Factor intervals and, given the nominal SI values, the SI ranges.

        Parameters
        ----------
        nominal : dict, optional
            Nominal SI value per parameter name.

        Returns
        -------
        dict
            ``{factors: {name: [lo, hi]}, si: {name: [lo, hi]}}``.
        """
        out = {"factors": {k: [float(a), float(b)] for k, (a, b) in zip(BOX_PARAMETERS, self.intervals)}}
        if nominal is not None:
            out["si"] = {k: [float(a * nominal[k]), float(b * nominal[k])]
                         for k, (a, b) in zip(BOX_PARAMETERS, self.intervals) if nominal.get(k)}
        return out


def model_set(box: UncertaintyBox, mass_scales: Sequence[float] = (), passive_stiffness: Sequence[float] = (),
              load_scales: Sequence[float] = ()) -> list[tuple[float, float, float]]:
    """Factors (mass, Kz, KIc) of the tuner's plant models: the nominal plant, then the box's corners.

    Parameters
    ----------
    box : UncertaintyBox
        The problem's box (its coil-lag interval is not a tuning model).
    mass_scales : sequence of float, optional
        Extra mass-scale factors (e.g. the effective mass of a vehicle mode over the
        module's share): every model is repeated with its mass factor times each scale.
    passive_stiffness : sequence of float, optional
        Per mass scale, a passive restoring stiffness as a fraction of the nominal Kz (e.g. the
        magnets' fringing field across their rails in a vehicle mode): the scaled copy's Kz factor
        is reduced by it times the model's mass factor (that spring carries the weight share).
    load_scales : sequence of float, optional
        Per mass scale, how much more of the problem's disturbance force the copy feels (e.g. a
        vertical gust on a canted heave mode, 1/cos(cant)): all three factors of the copy are
        divided by it, which leaves the loop's dynamics (they depend on ratios only) unchanged and
        lets the problem's own force enter as that mode feels it.

    Returns
    -------
    list of tuple
        Distinct factor triples, nominal ``(1, 1, 1)`` first, then the corners in
        ``itertools.product`` order of the sorted interval ends, then the scaled copies.
    """
    base = mode_models(box)
    out = list(base)
    for j, scale in enumerate(mass_scales):
        rho = passive_stiffness[j] if j < len(passive_stiffness) else 0.0
        g = load_scales[j] if j < len(load_scales) else 0.0
        out += [c for c in mode_models(box, scale, rho, g) if c not in out]
    return out


def mode_models(box: UncertaintyBox, mass_scale: float = 1.0, passive_stiffness: float = 0.0,
                load_scale: float = 0.0) -> list[tuple[float, float, float]]:
    """The nominal plant and the box's corners as one vehicle mode's loop sees them (see :func:`model_set`).

    With the defaults, the problem's own loop. ``load_scale`` <= 0 (a mode no load reaches as it is) leaves
    the problem's force as it is.
    """
    corners = itertools.product(*[sorted(set(iv)) for iv in (box.mass, box.stiffness, box.current_gain)])
    base = [(1.0, 1.0, 1.0)] + [c for c in corners if c != (1.0, 1.0, 1.0)]
    g = load_scale if load_scale > 0 else 1.0
    return [(float(m * mass_scale / g), float((k - m * passive_stiffness) / g), float(i / g)) for m, k, i in base]


@dataclass(frozen=True)
class PlantModel:
    """One plant model of a set: factors (mass, Kz, KIc) on the nominal plant, and the vehicle mode it stands for.

    ``scenarios`` names the scenarios whose time limits this model carries (None: every scenario): a vehicle mode
    carries only those that reach it as they are (the gust, in heave); the others reach each module with its own
    timing and are checked on the coupled vehicle.
    """

    factors: tuple[float, float, float]
    mode: str = "module loop"
    mode_factor: float = 1.0
    scenarios: tuple[str, ...] | None = None

    def carries(self, scenario: str) -> bool:
        return self.scenarios is None or scenario in self.scenarios

    def plant(self, nominal):
        """The model's (m, Kz, KIc) as an :class:`~maglev_opt.model.magnet.OperatingPoint` of ``nominal``."""
        from .magnet import OperatingPoint

        fm, fk, fi = self.factors
        return OperatingPoint(nominal.mass * fm, nominal.stiffness * fk, nominal.current_gain * fi, "model")


@dataclass(frozen=True)
class ModelSet:
    """The plant models a design is tuned against and checked at: the nominal plant first, then the box's corners,
    then (a decentralized design in physics mode) the same as every vehicle mode's modules see them, or (a modal
    channel) the box as that channel's mode sees it. One set for the tuner, the check, the sweep and certify."""

    models: tuple[PlantModel, ...]

    @classmethod
    def of(cls, box: UncertaintyBox, *, channel=None, vehicle_modes: Sequence = (), nominal_only: bool = False) -> ModelSet:
        """The set for a channel of the controller (a :class:`~maglev_opt.model.channels.TuningMode`, or None for the
        module loop) and the vehicle modes a shared design must also hold; ``nominal_only``: the nominal plant alone
        (the closed-form mode's spec)."""
        if nominal_only:
            return cls((PlantModel((1.0, 1.0, 1.0)),))
        if channel is not None:
            factors = mode_models(box, channel.mass_factor, channel.passive_stiffness, channel.load_scale)
            return cls(tuple(PlantModel(f, channel.name, channel.mass_factor) for f in factors))
        factors = model_set(box)
        models = [PlantModel(f) for f in factors]
        for k, mode in enumerate(vehicle_modes):
            grown = model_set(box, *zip(*[(m.mass_factor, m.passive_stiffness, m.load_scale) for m in vehicle_modes[:k + 1]]))
            models += [PlantModel(f, mode.name, mode.mass_factor, tuple(mode.scenarios)) for f in grown[len(factors):]]
            factors = grown
        return cls(tuple(models))

    def __len__(self) -> int:
        return len(self.models)

    def __iter__(self):
        return iter(self.models)

    def __getitem__(self, i) -> PlantModel:
        return self.models[i]

    @property
    def factors(self) -> list[tuple[float, float, float]]:
        return [m.factors for m in self.models]

    def parameters(self, nominal) -> np.ndarray:
        """(3, M): each model's [m, Kz, KIc] as a column, the closed loop's ``plant`` input over the set."""
        f = np.array(self.factors, dtype=float).T
        return np.array([[nominal.mass], [nominal.stiffness], [nominal.current_gain]]) * f

    def carrying(self, scenario: str) -> np.ndarray:
        """bool (M,): the models that carry ``scenario``'s time limits."""
        return np.array([m.carries(scenario) for m in self.models])
