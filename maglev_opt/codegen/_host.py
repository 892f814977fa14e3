"""The C step compiled on the host: the compiler's static checks, the step through ctypes, and the closed-loop proof
that both builds are the Python law on the loops the step closes."""

from __future__ import annotations

import ctypes
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from ..analysis.sampled import simulate_sampled
from ..model.sampled import ChannelLoops, ControlLaw, SampledLoop, VehicleLaw, step_samples
from ..parallel import fork_map
from ._c import C_FLAGS, STEP_NAME

#: Relative agreement the double-precision C closed loop must reach with the Python discrete loop.
HOST_TOLERANCE = 1e-12
#: Stated bound on the float build's closed loop against the double one, relative to each signal's peak
#: (float32 rounding is 6e-8; measured 1.1e-6 to 1.2e-6 on the worksheet's designs over every scenario's full horizon).
FLOAT_BOUND = 1e-5
#: The same bound for a step whose loops measure sums of several module sensors (a modal controller's: 12-term sums
#: with alternating signs for sway, pitch, yaw), which cancel: float32 rounding relative to a channel's own peak is
#: larger (measured 1.11e-5 on the worksheet's modal tuning, gust, 1 s horizon; the float build equals Python's
#: float32 law exactly, so this is float32 arithmetic, not a defect of the C).
SUMMED_FLOAT_BOUND = 1e-4


def float_bound(law: ControlLaw | VehicleLaw) -> float:
    """:data:`FLOAT_BOUND`, or :data:`SUMMED_FLOAT_BOUND` when a loop of ``law`` measures a sum of module sensors or the
    law drives a chopper: a normal-conducting magnet's voltage and current rate are wc (Ic - dI), the difference of two
    nearly equal currents, whose peak on a slow scenario is small beside the command's float32 rounding (measured 1.07e-5
    on a 1.25 t urban module's 6 s descent, every other signal within 2.3e-6; the float build equals Python's float32
    law exactly there too)."""
    summed = int(np.max(np.count_nonzero(law.rows, axis=1))) > 1
    return SUMMED_FLOAT_BOUND if summed or law.chopper is not None else FLOAT_BOUND


def compile_host(source_dir: Path, precision: str, build: Path) -> Path:
    """The ``precision`` build of the step under ``source_dir`` as a shared library in ``build``."""
    cc = shutil.which("cc")
    if cc is None:
        raise RuntimeError("no C compiler 'cc' on PATH")
    lib = build / f"lib{STEP_NAME}_{precision}.so"
    src = build / precision
    src.mkdir(parents=True, exist_ok=True)
    for f in (source_dir / precision).iterdir():
        shutil.copy(f, src / f.name)
    cmd = [cc, *C_FLAGS, "-shared", "-fPIC", str(src / f"{STEP_NAME}.c"), "-o", str(lib)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr}")
    return lib


def static_checks(compiler: str, source: Path, flags, build: Path) -> dict:
    """The compiler's own call graph and stack usage of the step (-fcallgraph-info=su): recursion, allocation, stack.

    Recursion is a cycle in the call graph; allocation is a call to malloc and kin; a stack that is
    not "static" would be alloca or a variable-length array.
    """
    build.mkdir(parents=True, exist_ok=True)
    obj = build / (source.stem + ".o")
    cmd = [compiler, *flags, "-c", "-fcallgraph-info=su", str(source), "-o", str(obj)]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=build)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr}")
    graph = (build / (source.stem + ".ci")).read_text()
    edges = re.findall(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', graph)
    stacks = {name: (int(size), kind) for name, size, kind in re.findall(r'title: "([^"]+)" label: "[^"]*?\\n(\d+) bytes \((\w+)\)"', graph)}
    calls: dict[str, set] = {}
    for a, b in edges:
        calls.setdefault(a, set()).add(b)

    def reaches(start, target, seen=()):
        return any(n == target or (n not in seen and reaches(n, target, seen + (n,))) for n in calls.get(start, ()))

    recursive = sorted(f for f in calls if reaches(f, f))
    allocators = sorted({b for _, b in edges if b in ("malloc", "calloc", "realloc", "free", "alloca")})
    step = stacks.get(STEP_NAME, (None, None))
    return {"compiler": compiler, "recursive_functions": recursive, "allocators_called": allocators,
            "non_static_stack": sorted(n for n, (_, kind) in stacks.items() if kind != "static"),
            "step_stack_bytes": step[0], "calls": sorted(f"{a} -> {b}" for a, b in edges),
            "passed": not recursive and not allocators and all(kind == "static" for _, kind in stacks.values())}


def _c_function(lib_path: Path, precision: str, in_sizes, out_sizes):
    """The compiled step with ``len(in_sizes)`` dense inputs and ``len(out_sizes)`` outputs as a Python function of
    sequences, returning a tuple of lists (through ctypes, casadi_real ``precision``)."""
    real = ctypes.c_float if precision == "float" else ctypes.c_double
    lib = ctypes.CDLL(str(lib_path))
    fn = getattr(lib, STEP_NAME)
    fn.restype = ctypes.c_int
    ins, outs = [(real * n)() for n in in_sizes], [(real * n)() for n in out_sizes]
    arg = (ctypes.POINTER(real) * len(ins))(*(ctypes.cast(b, ctypes.POINTER(real)) for b in ins))
    res = (ctypes.POINTER(real) * len(outs))(*(ctypes.cast(b, ctypes.POINTER(real)) for b in outs))

    def call(*inputs):
        for buf, values in zip(ins, inputs):
            buf[:] = [float(v) for v in values]
        if fn(arg, res, None, None, 0) != 0:
            raise RuntimeError("the C step returned an error")
        return tuple(list(b) for b in outs)

    call.library = lib  # keep the library alive as long as the step
    return call


def c_step(lib_path: Path, precision: str, law: ControlLaw | VehicleLaw):
    """The compiled step of ``law`` through ctypes, with ``law.step``'s calling convention: ``step(x3, measurements)
    -> (x3_next, coil, sc)`` of the module law, ``step(state, gaps, velocities, accelerations) -> (state_next, coil,
    sc)`` (arrays) of the law of all modules."""
    signature = law.signature
    call = _c_function(lib_path, precision, (signature.state, *(size for _, size in signature.inputs)), signature.outputs)
    step = law.step_of(call)
    step.library = call.library
    return step


def relative_error(a, b) -> float:
    """max |a - b| / max |b| per column, the worst column (a column that is zero throughout compares absolutely)."""
    a, b = np.atleast_2d(np.asarray(a, float).T).T, np.atleast_2d(np.asarray(b, float).T).T
    scale = np.maximum(np.max(np.abs(b), axis=0), 1e-300)
    return float(np.max(np.max(np.abs(a - b), axis=0) / scale))


#: Samples at the start of every closed-loop run on which the per-sample Python law (``law.step``, the oracle) is
#: compared bit for bit with the law evaluated at every sample at once (:func:`~maglev_opt.model.sampled.step_samples`).
ORACLE_WINDOW = 300


def recording(step):
    """``step`` that keeps every call's (inputs, outputs), as ``step.calls``: what the C was given and gave back."""
    calls = []

    def run(*args):
        out = step(*args)
        calls.append((args, out))
        return out

    run.calls = calls
    return run


def _columns(values) -> np.ndarray:
    """One argument or output of every recorded call as a (K, size) float array."""
    return np.array([np.ravel(np.asarray(v, dtype=float)) for v in values])


def law_disagreement(law: ControlLaw | VehicleLaw, calls, dtype) -> dict:
    """The Python law at the inputs the C step was given at every sample of its run (``calls`` of :func:`recording`),
    in ``dtype`` arithmetic, against what the C gave back.

    ``relative_error`` is that of the C's (state_next, coil, sc) against the law's (:func:`relative_error`, worst
    output); 0 means the C is the law at every sample it met, so its closed loop is the Python law's closed loop
    sample for sample (both drive the same Python plant). The law at all samples at once is
    :func:`~maglev_opt.model.sampled.step_samples`; the per-sample ``law.step`` (the oracle) is compared with it bit for
    bit on the first :data:`ORACLE_WINDOW` samples.
    """
    n_args = len(calls[0][0])
    args = [_columns([c[0][i] for c in calls]) for i in range(n_args)]
    got = [_columns([c[1][i] for c in calls]) for i in range(3)]
    expected = [np.asarray(e, dtype=float) for e in step_samples(law, args[0], args[1:], dtype)]
    window = min(ORACLE_WINDOW, len(calls))
    oracle = [_columns([law.step(*c[0], dtype=dtype)[i] for c in calls[:window]]) for i in range(3)]
    return {"relative_error": max(relative_error(g, e) for g, e in zip(got, expected)),
            "samples_differing": int(np.sum(np.any(np.hstack([g != e for g, e in zip(got, expected)]), axis=1))),
            "oracle_window": window, "oracle_equal": all(np.array_equal(o, e[:window]) for o, e in zip(oracle, expected))}


def host_proof(loop: SampledLoop | ChannelLoops, law: ControlLaw | VehicleLaw, scenarios: dict, source_dir: Path, build: Path) -> dict:
    """Both builds in closed loop against the Python discrete plant, scenario by scenario: ``loop`` is the module loop
    of the module law, the channel loops side by side of the law of all modules (``loop.module_step``).

    Each build flies every scenario's whole horizon in closed loop; at every sample the Python law is evaluated at the
    inputs the build was given (:func:`law_disagreement`: double against the float64 law, float against the float32
    law). ``double_vs_python`` 0 means the double build's closed loop is the Python closed loop, sample for sample;
    ``float_vs_python_double`` is the float build's closed loop against that one (float32 rounding, within
    :func:`float_bound`).
    """
    lib_double = compile_host(source_dir, "double", build)
    lib_float = compile_host(source_dir, "float", build)
    rows = {}
    worst, worst_float, worst_float32, oracle = 0.0, 0.0, 0.0, True
    def fly(scenario):
        runs, checks = {}, {}
        for lib, precision, dtype in ((lib_double, "double", np.float64), (lib_float, "float", np.float32)):
            step = recording(c_step(lib, precision, law))
            runs[precision] = simulate_sampled(loop, law, scenario, step=loop.module_step(step))
            checks[precision] = law_disagreement(law, step.calls, dtype)
        return runs, checks

    # Each scenario's flights and checks are independent of the others': on the cores (the libraries are loaded before
    # the fork, so every worker runs the same compiled code).
    for name, (runs, checks) in zip(scenarios, fork_map(fly, list(scenarios.values()))):
        c_run, f_run = runs["double"], runs["float"]
        err, f32err = checks["double"]["relative_error"], checks["float"]["relative_error"]
        ferr = max(relative_error(f_run.y, c_run.y), relative_error(f_run.commands, c_run.commands))
        worst, worst_float, worst_float32 = max(worst, err), max(worst_float, ferr), max(worst_float32, f32err)
        oracle = oracle and checks["double"]["oracle_equal"] and checks["float"]["oracle_equal"]
        rows[name] = {"steps": len(c_run.t) - 1, "double_vs_python": err, "float_vs_python_double": ferr,
                      "float_vs_python_float32": f32err, "samples_differing": checks["double"]["samples_differing"],
                      "float32_samples_differing": checks["float"]["samples_differing"],
                      "oracle_window": checks["double"]["oracle_window"],
                      "oracle_equal": checks["double"]["oracle_equal"] and checks["float"]["oracle_equal"]}
    checks = static_checks(shutil.which("cc"), source_dir / "double" / f"{STEP_NAME}.c", C_FLAGS, build / "static")
    bound = float_bound(law)
    passed = worst <= HOST_TOLERANCE and worst_float <= bound and oracle and checks["passed"]
    return {"status": "passed" if passed else "failed", "compiler": shutil.which("cc"), "flags": list(C_FLAGS), "static_checks": checks,
            "tolerance": HOST_TOLERANCE, "float_bound": bound, "max_relative_error": worst,
            "float_max_relative_error": worst_float, "float_vs_float32_max_relative_error": worst_float32,
            "oracle_window": ORACLE_WINDOW, "oracle_equal": oracle, "scenarios": rows}
