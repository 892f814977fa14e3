"""Heatmaps of a sweep over its first two axes (PNG and SVG), read back from the SQLite file."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np

from ..results import RATE
from .field_units import OBJECTIVE_UNITS
from .figures import display_unit, plt, save, sig3

#: (column, title, SI unit) of each heatmap.
HEATMAPS = (
    ("cf_Kf", "closed-form Kf", "A/m"),
    ("cf_omega_z", "closed-form double zero omega_z", "rad/s"),
    ("cf_bandwidth", "achieved bandwidth (closed form)", "rad/s"),
    ("cf_gust_peak_gap_error", "peak gap error, gust (closed form)", "m"),
    ("cf_combined_peak_coil_current", "peak coil ampere-turns, all scenarios (closed form)", "A"),
    ("cf_Ms", "Ms (closed form)", "1"),
    ("cf_decay_rate", "certified decay rate (closed form)", RATE),
    ("tuning_gain", "where tuning beats the closed form: 1 - tuned/closed-form gust gap error", "1"),
)


#: Cell values are written into the cells of a grid of at most this many (the default sweep's 5 x 5 and up to 20 x 20);
#: a finer grid's cells are too small to carry a number, and the colour bar alone reads it.
ANNOTATE_MAX_CELLS = 400


def _display(problem, si_unit: str):
    """(display unit, factor) of a value in ``si_unit``: the problem's display units where one applies, else SI."""
    return display_unit(si_unit, problem.display)


def _cell_text(v: float) -> str:
    return sig3(v)


def annotate_cells(ax, x, y, Z, mesh=None, text=_cell_text) -> int:
    """Write each finite cell's value (``text`` of it) into its cell, dark on light colours and light on dark ones;
    nothing on a grid of more than ANNOTATE_MAX_CELLS cells. Returns the number of cells written."""
    Z = np.asarray(Z, dtype=float)
    if Z.size > ANNOTATE_MAX_CELLS:
        return 0
    size = float(np.clip(70.0 / max(Z.shape), 4.0, 8.0))
    written = 0
    for (j, i), v in np.ndenumerate(Z):
        if not np.isfinite(v):
            continue
        color = "black"
        if mesh is not None:
            r, g, b, _ = mesh.cmap(mesh.norm(v))
            color = "white" if 0.299 * r + 0.587 * g + 0.114 * b < 0.5 else "black"
        ax.text(x[i], y[j], text(v), ha="center", va="center", fontsize=size, color=color)
        written += 1
    return written


_NOT_TUNED = ("off", "tuner_unavailable")
NO_DESIGN = "no_feasible_design_found"  # TuneStatus.NO_FEASIBLE_DESIGN_FOUND: a search found none, never "infeasible"


def _read(con, grid, column: str) -> np.ndarray:
    """``column`` over (axis 1, axis 0) as an object array (None where the point is missing or NULL)."""
    ax0, ax1 = grid.axes[0], grid.axes[1]
    where = " AND ".join(f'"i_{a.key}" = 0' for a in grid.axes[2:]) or "1"
    Z = np.full((ax1.points, ax0.points), None, dtype=object)
    for i, j, v in con.execute(f'SELECT "i_{ax0.key}", "i_{ax1.key}", "{column}" FROM points WHERE {where}'):
        Z[j, i] = v
    return Z


def _numbers(Z: np.ndarray) -> np.ndarray:
    return np.array([[np.nan if v is None else float(v) for v in row] for row in Z])


def tuned_outcome(con, grid) -> np.ndarray:
    """At each point what decides the tuned design: its active limits ("; "-joined), "no feasible design found:
    <the limits that fight>", or the tuner's status where it ended otherwise (None where the point was not tuned)."""
    status, active = _read(con, grid, "tuned_status"), _read(con, grid, "tuned_active_limits")
    binding = _read(con, grid, "tuned_binding_limits")
    out = np.full(status.shape, None, dtype=object)
    for index, s in np.ndenumerate(status):
        if s is None or s in _NOT_TUNED:
            continue
        if s == "optimal":
            out[index] = "no active limit" if active[index] in (None, "none") else active[index]
        else:
            out[index] = (f"no feasible design found: {binding[index]}" if s == NO_DESIGN and binding[index]
                          else f"not solved ({s})")
    return out


def closed_form_violations(con, grid) -> np.ndarray:
    """At each point the limits the closed form breaks ("; "-joined), "meets every limit", or None (not checked)."""
    broken = _read(con, grid, "cf_violated_limits")
    return np.array([[None if v is None else ("meets every limit" if v == "none" else v) for v in row] for row in broken],
                    dtype=object)


def _axes(problem, grid, ax):
    """Plot coordinates of the first two axes in display units, with the axis labels set; the grid's own values as
    ticks where there are few enough to label."""
    coords = []
    for axis, (set_label, set_ticks) in zip(grid.axes[:2], ((ax.set_xlabel, ax.set_xticks), (ax.set_ylabel, ax.set_yticks))):
        unit, factor = _display(problem, axis.unit)
        values = factor * np.asarray(axis.values, dtype=float)
        set_label(f"{axis.key} [{unit}]")
        if len(values) <= 12:
            set_ticks(values, [f"{v:.4g}" for v in values])
        coords.append(values)
    return coords[0], coords[1]


def _categorical(problem, grid, labels: np.ndarray, title: str, out: Path, stem: str) -> list[str]:
    """One colour per distinct label, named in the legend; blank where the label is None."""
    names = sorted({v for v in labels.ravel() if v is not None})
    if not names:
        return []
    codes = np.array([[np.nan if v is None else names.index(v) for v in row] for row in labels])
    fig, ax = plt.subplots(figsize=(7.2, 4.8 + 0.22 * len(names)))
    x, y = _axes(problem, grid, ax)
    cmap = plt.get_cmap("tab20", max(len(names), 2))
    mesh = ax.pcolormesh(x, y, np.ma.masked_invalid(codes), shading="nearest", cmap=cmap, vmin=-0.5,
                         vmax=max(len(names), 2) - 0.5, rasterized=True)
    # Each cell carries the number of its label in the legend.
    annotate_cells(ax, x, y, codes, mesh, text=lambda v: f"{int(v) + 1}")
    ax.tick_params(axis="x", labelrotation=45)  # the legend below takes the width: the axis is narrow
    for k, name in enumerate(names):
        ax.fill([], [], color=cmap(k), label=f"{k + 1}: {name}")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), fontsize=7, ncol=1, frameon=False)
    ax.set_title(f"{problem.name}: {title}", fontsize=9)
    fig.tight_layout()
    return save(fig, out, stem)


def _objective_map(problem, grid, con, out: Path) -> list[str]:
    """The best achievable objective where the tuner found a verified optimum; points without a design and unsolved ones marked."""
    status = _read(con, grid, "tuned_status")
    if all(s is None or s in _NOT_TUNED for s in status.ravel()):
        return []
    objective = problem.section("tune").objective
    unit, factor = _display(problem, OBJECTIVE_UNITS.get(objective, "-"))
    Z = factor * np.where(status == "optimal", _numbers(_read(con, grid, "tuned_objective")), np.nan).astype(float)
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    x, y = _axes(problem, grid, ax)
    if np.isfinite(Z).any():
        mesh = ax.pcolormesh(x, y, np.ma.masked_invalid(Z), shading="nearest", cmap="viridis", rasterized=True)
        fig.colorbar(mesh, ax=ax, label=f"{objective} [{unit}]")
        annotate_cells(ax, x, y, Z, mesh)
    X, Y = np.meshgrid(x, y)
    for mask, marker, color, label in ((status == NO_DESIGN, "x", "red", "no feasible design found (see the least-violation map)"),
                                       (np.vectorize(lambda s: s not in (None, "optimal", NO_DESIGN, *_NOT_TUNED))(status),
                                        "o", "grey", "not solved (iteration limit, failure, not verified)")):
        if mask.any():
            ax.scatter(X[mask], Y[mask], marker=marker, color=color, label=label, s=18)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{problem.name}: best achievable {objective} under every limit (tuned, worst model)", fontsize=9)
    return save(fig, out, "heatmap_tuned_objective")


def _least_violation_map(problem, grid, con, out: Path) -> list[str]:
    """Where no feasible design was found: how far from feasible the least-violating design found is (its largest
    normalized violation, value / bound - 1, independent check), and the verified optima's region outlined."""
    status = _read(con, grid, "tuned_status")
    Z = np.where(status == NO_DESIGN, _numbers(_read(con, grid, "tuned_least_violation")), np.nan).astype(float)
    if not np.isfinite(Z).any():
        return []
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    x, y = _axes(problem, grid, ax)
    mesh = ax.pcolormesh(x, y, np.ma.masked_invalid(Z), shading="nearest", cmap="magma_r", rasterized=True)
    fig.colorbar(mesh, ax=ax, label="least largest normalized violation [1]")
    annotate_cells(ax, x, y, Z, mesh)
    feasible = (status == "optimal").astype(float)
    if 0 < feasible.sum() < feasible.size and min(len(x), len(y)) > 1:
        ax.contour(x, y, feasible, levels=[0.5], colors="cyan", linewidths=1.5)
        ax.plot([], [], color="cyan", label="boundary of the verified optima")
        ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{problem.name}: how far from feasible where no design was found (a min-max over the gain box)", fontsize=9)
    return save(fig, out, "heatmap_tuned_least_violation")


def value_map(problem, grid, Z_si: np.ndarray, column: str, title: str, unit: str):
    """The heatmap of one column (``Z_si``: its SI values over (axis 1, axis 0), NaN where missing), everything in the
    problem's display units: the axes, the colour bar and the value written in each cell."""
    shown, factor = _display(problem, unit)
    Z = factor * np.asarray(Z_si, dtype=float)
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    x, y = _axes(problem, grid, ax)
    mesh = ax.pcolormesh(x, y, np.ma.masked_invalid(Z), shading="nearest", cmap="viridis",
                         rasterized=True)  # a 50 x 50 mesh as SVG vectors was 0.5 MB a figure
    fig.colorbar(mesh, ax=ax, label=f"{column} [{shown}]")
    annotate_cells(ax, x, y, Z, mesh)
    if column == "cf_combined_peak_coil_current" and np.isfinite(Z).any():
        limit = factor * problem.limits.coil_ampere_turns
        if np.nanmin(Z) < limit < np.nanmax(Z):
            ax.contour(x, y, Z, levels=[limit], colors="red", linewidths=1.5)
            ax.plot([], [], color="red", label="coil limit")
            ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{problem.name}: {title}", fontsize=9)
    return fig


def _value_map(problem, grid, con, out: Path, column: str, title: str, unit: str) -> list[str]:
    return save(value_map(problem, grid, _numbers(_read(con, grid, column)), column, title, unit), out, f"heatmap_{column}")


def _figure_jobs() -> list:
    """Each heatmap as (function, arguments after problem, grid, con, out): independent of one another."""
    jobs = [(_value_map, spec) for spec in HEATMAPS]
    jobs += [(_objective_map, ()), (_least_violation_map, ())]
    jobs += [(lambda problem, grid, con, out: _categorical(
        problem, grid, tuned_outcome(con, grid), "what decides the tuned design: its active limits, or the limits that fight "
        "where none was found", out, "heatmap_tuned_active_limits"), ()),
        (lambda problem, grid, con, out: _categorical(
            problem, grid, closed_form_violations(con, grid), "limits the closed form breaks (independent check)", out,
            "heatmap_cf_violated_limits"), ())]
    return jobs


def heatmaps(db: Path, grid, problem, out: Path) -> list[str]:
    """One heatmap per HEATMAPS entry over (axis 0, axis 1), and the tuned outcome's maps; other axes at their first
    value. Failed points blank. The figures are independent, so they are drawn on the cores (12 figures, 24 files:
    7 s on one core of this machine), each worker reading the database itself."""
    from ..parallel import fork_map

    if len(grid.axes) < 2:
        return []

    def draw(job) -> list[str]:
        fn, args = job
        con = sqlite3.connect(db)  # a connection per process: sqlite3 connections do not cross a fork
        try:
            return fn(problem, grid, con, out, *args)
        finally:
            con.close()

    return [name for names in fork_map(draw, _figure_jobs()) for name in names]
