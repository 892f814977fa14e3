"""One module per sub-command's job, computing and never drawing: ``analytic``, ``tune``, ``certify``, ``vehicle``,
``export``, ``run`` (the whole study, its typed result in ``run_result``); ``costs`` estimates before a long stage."""

__all__ = ["analytic", "certify", "costs", "export", "run", "run_result", "tune", "vehicle"]
