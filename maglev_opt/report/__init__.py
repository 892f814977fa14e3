"""Drawing only, and the only place matplotlib is imported: figures, the HTML report, and the run's figures drawn
from its typed result after each stage (``run_figures``, with ``run_study``)."""

__all__ = ["design_figures", "export_figures", "figures", "html", "run_figures", "sweep_figures", "vehicle_figures"]
