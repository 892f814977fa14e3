"""Sweeps over plant keys (mass, gap, ...): one evaluator per worker, warm starts along the grid, results in SQLite."""

from ..interrupts import folder_lock
from ..parallel import single_threaded_blas
from ._evaluate import DESIGN_COLUMNS, NONDETERMINISTIC, PointEvaluator, design_figures
from ._executors import max_workers
from ._grid import Axis, GridPoint, SweepGrid, sweep_grid
from ._metrics import dominant_mode, loop_figures, scenario_peaks
from ._run import SweepResult, run_sweep
from ._store import export_csv, read_table, read_units

__all__ = [
    "Axis", "DESIGN_COLUMNS", "GridPoint", "NONDETERMINISTIC", "PointEvaluator", "SweepGrid", "SweepResult",
    "design_figures", "dominant_mode", "export_csv", "folder_lock", "loop_figures", "max_workers", "read_table", "read_units", "run_sweep",
    "scenario_peaks", "single_threaded_blas", "sweep_grid",
]
