"""maglev-opt: levitation control design for an EMS maglev train.

``import maglev_opt as mo`` gives the library (:mod:`maglev_opt.api`), one function per job of the command line:

* :func:`load_problem` (``Problem.with_`` to change keys afterwards), :class:`Problem`;
* :func:`closed_form`, :func:`tune`, :func:`resolve_design` -> a :class:`Controller` with gains;
* :func:`certify_design`, :func:`simulate` (a :class:`Response` with ``.peak``, ``.plot``, ``.to_dataframe``),
  :func:`compare` (several Responses overlaid in display units),
  :func:`vehicle_study`, :func:`run` (the whole study into a directory, with :class:`SweepOptions` and :class:`RunSettings`);
* the errors every job raises on purpose: :class:`MaglevError` and its :class:`ProblemError`, :class:`UsageError`,
  :class:`DesignFailure`.

The names are imported on first use (PEP 562): ``import maglev_opt`` stays cheap, so ``maglev-opt --help`` does.
"""

import os as _os

# Every matrix here is small (<= ~30 states): OpenBLAS threads only contend. On a loaded 2-core
# machine a 13x13 expm took 15 ms with its default threads and 0.07 ms with one (measured). Set
# before numpy is first imported; an explicit setting in the environment wins.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_name, "1")

from .lazy import lazy_exports as _lazy_exports  # noqa: E402

#: The module -> the public names it defines. No name may be a subpackage's or module's of maglev_opt: the import
#: system binds ``maglev_opt.<sub>`` to the submodule on its first import, over the export (tests/test_api.py).
_MODULES = {
    ".api": ("SCENARIOS", "Response", "certify_design", "closed_form", "compare", "load_problem", "resolve_design",
             "run", "simulate", "tune", "vehicle_study"),
    ".errors": ("DesignFailure", "MaglevError", "ProblemError", "UsageError"),
    ".jobs.run": ("RunSettings", "SweepOptions"),
    ".problem": ("Problem",),
    ".vehicle": ("Controller",),
}
__all__, __getattr__, __dir__ = _lazy_exports(__name__, globals(), _MODULES)
