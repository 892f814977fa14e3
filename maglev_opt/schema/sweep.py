"""The ``[sweep]`` problem-file section: grids over plant keys, tuning mode, certificate and chunking."""

from __future__ import annotations

import dataclasses

from .. import units as U
from ..problem import PlantSpec, key

#: Suffixes of the three keys each sweepable plant key gets: ``mass_from``, ``mass_to``, ``mass_points``.
AXIS_SUFFIXES = ("from", "to", "points")


def sweepable_plant_keys() -> tuple[str, ...]:
    """Plant keys that carry a dimension (every one of them may be swept)."""
    return tuple(f.name for f in dataclasses.fields(PlantSpec) if isinstance(f.metadata["spec"].kind, U.Dimension))


def _axis_fields() -> list[tuple]:
    # The axis keys are generated from PlantSpec so that "any plant key may be swept"
    # stays true when the plant grows a key, and each range is parsed with the plant
    # key's own dimension by the one shared parser.
    rows = []
    for f in dataclasses.fields(PlantSpec):
        spec = f.metadata["spec"]
        if not isinstance(spec.kind, U.Dimension):
            continue
        name = f.name
        example = spec.example or f'"1 {spec.kind.si_unit}"'
        rows.append((f"{name}_from", float | None, key(spec.kind, None, example=example, doc=f"first value of plant.{name} in the sweep")))
        rows.append((f"{name}_to", float | None, key(spec.kind, None, example=example, doc=f"last value of plant.{name} in the sweep")))
        rows.append((f"{name}_points", int, key(int, 0, minimum=0, maximum=100000,
                                                 doc=f"number of evenly spaced values of plant.{name}; 0 = not swept")))
    return rows


SweepSpec = dataclasses.make_dataclass(
    "SweepSpec",
    _axis_fields() + [
        ("tuning", str, key(str, "free", choices=("free", "closed_form", "off"),
                            doc="tuned design per point: 'free' NLP tuning, 'closed_form' imposes the worksheet spec "
                                "(its optimum must equal the closed form), 'off' closed form only")),
        ("certificate", bool, key(bool, True, doc="certify each design's decay rate (Lyapunov, checked exactly)")),
        ("chunk_points", int, key(int, 25, minimum=1, maximum=100000,
                                  doc="points per work unit; a unit is a stretch of the grid solved with warm starts")),
    ],
    frozen=True,
)
SweepSpec.__module__ = __name__  # so that instances pickle (they travel to pool and Dask workers)
SweepSpec.__doc__ = "Grids over plant keys (``<key>_from``, ``<key>_to``, ``<key>_points``) and how each point is designed."

SECTIONS = {"sweep": SweepSpec}
