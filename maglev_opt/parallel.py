"""Independent solves on the machine's cores: the tuner's multistart and a modal controller's channels.

One rule for every use: a fork pool of at most one process per core, whose workers die with the process
that started them (even by kill -9) and never start pools of their own, so a sweep worker that tunes, or
a channel whose tuning runs a multistart, stays one process. Where fork is unavailable, or there is one
core, or this is already a worker, the work runs in this process, in order. Results come back in the
order of the items either way, so the outcome never depends on the pool.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor

__all__ = ["die_with_parent", "fork_map", "in_worker", "kill_workers", "single_threaded_blas", "usable_cores"]

_PR_SET_PDEATHSIG = 1
_IN_WORKER = False
# The work of the current fork_map: the children inherit it with the fork, so nothing unpicklable (CasADi
# solvers, a Tuner) crosses a pipe; only the items and the results do.
_WORK: dict = {}


def die_with_parent(parent: int) -> None:
    """Pool initializer: end this worker when its parent dies, even by kill -9 (nothing else would).

    Linux delivers SIGKILL on the parent's death (prctl PR_SET_PDEATHSIG); the
    parent may already be gone by the time this runs, hence the check after it.
    Elsewhere a daemon thread polls the parent instead.

    Ctrl-C reaches the whole process group: a worker ignores it and leaves the decision to the parent,
    which records the interrupt and kills its workers (``maglev_opt.interrupts``); SIGTERM ends a worker
    at once, whatever handler it inherited.
    """
    global _IN_WORKER
    _IN_WORKER = True
    single_threaded_blas()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        def watch():
            while os.getppid() == parent:
                time.sleep(1.0)
            os._exit(1)

        threading.Thread(target=watch, daemon=True).start()
    if os.getppid() != parent:
        os._exit(1)


_BLAS_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads64_", "openblas_set_num_threads")


def single_threaded_blas() -> None:
    """Limit every loaded OpenBLAS to one thread.

    The matrices here are 3-30 states; measured on the 2-core machine with other
    work running, OpenBLAS's threads spinning on them made scipy's expm 10x
    slower (13 ms instead of 1 ms), and a module-loop tune's forked starts 1.5x
    slower (and their rounding, so their path, depend on the thread count).
    Workers are already one per core.
    """
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # for processes started from here
    try:
        with open("/proc/self/maps") as maps:
            libs = {line.split()[-1] for line in maps if "openblas" in line.lower() and line.rstrip().endswith(".so")}
    except OSError:
        return
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _BLAS_SETTERS:
            if hasattr(lib, name):
                getattr(lib, name)(1)
                break


def in_worker() -> bool:
    """Whether this process is a worker of a pool (a sweep's or a fork_map's): it starts none of its own."""
    return _IN_WORKER or multiprocessing.current_process().daemon


def usable_cores() -> int:
    """The cores this process may use (its CPU affinity where the OS tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _call(index: int):
    fn, items = _WORK["fn"], _WORK["items"]
    return fn(items[index])


def fork_map(fn: Callable, items: Sequence, *, workers: int | None = None) -> list:
    """``[fn(item) for item in items]``, on up to ``workers`` (default: the usable cores) forked processes.

    ``fn`` and ``items`` reach the workers by the fork itself (they need not pickle); each result is pickled
    back. In a worker, with one item or one core, or without fork, it is the plain list comprehension.
    """
    items = list(items)
    workers = min(usable_cores() if workers is None else workers, len(items))
    if workers <= 1 or in_worker() or "fork" not in multiprocessing.get_all_start_methods():
        return [fn(item) for item in items]
    _WORK.update(fn=fn, items=items)
    others = set(multiprocessing.active_children())
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork"),
                               initializer=die_with_parent, initargs=(os.getpid(),))
    try:
        results = list(pool.map(_call, range(len(items))))
    except BaseException:
        # A library caller's Ctrl-C (the workers ignore SIGINT) or a failure: the running items are not waited
        # for, their workers are killed.
        kill_workers(others)
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        _WORK.clear()
    pool.shutdown()
    return results


def kill_workers(others: set) -> None:
    """Kill this process's pool workers started since ``others`` (``multiprocessing.active_children()`` then)."""
    for process in set(multiprocessing.active_children()) - others:
        process.kill()
