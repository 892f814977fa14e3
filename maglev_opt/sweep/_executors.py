"""Where work units run: in this process, on a local process pool, or on a Dask distributed cluster."""

from __future__ import annotations

import itertools
import multiprocessing
import os
from collections.abc import Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from ..errors import UsageError
from ..parallel import die_with_parent, kill_workers
from ._evaluate import run_chunk


def max_workers() -> int:
    """The most local worker processes a sweep may start: 4 per core.

    Each worker holds its own loop model and tuner (a few hundred MB) and a fork
    pool starts them all at once, so beyond a few per core they only cost memory;
    ``--workers 100000`` would fork the machine to a halt.
    """
    return 4 * (os.cpu_count() or 1)




def run_units(units: Iterable[tuple], *, executor: str, workers: int, scheduler: str | None) -> Iterator[list[dict]]:
    """Yield each unit's rows as it completes. A unit is ``run_chunk``'s argument tuple; ``units`` is consumed lazily."""
    if executor == "dask":
        yield from _dask(list(units), workers, scheduler)
    elif workers <= 1:
        for unit in units:
            yield run_chunk(*unit)
    else:
        # fork: workers start in milliseconds with everything imported; nothing here holds
        # threads that a fork could copy in a locked state (tqdm's monitor thread is off).
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        others = set(multiprocessing.active_children())
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context(method),
                                   initializer=die_with_parent, initargs=(os.getpid(),))
        try:
            # A few units in flight per worker, the rest still unmade: a large grid never sits in the queue.
            pending = set()
            source = iter(units)
            for unit in itertools.islice(source, 2 * workers):
                pending.add(pool.submit(run_chunk, *unit))
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in finished:
                    for unit in itertools.islice(source, 1):
                        pending.add(pool.submit(run_chunk, *unit))
                    yield future.result()
        except BaseException:
            # A library caller's Ctrl-C (KeyboardInterrupt; the workers ignore SIGINT) or a failure: the running
            # units are not waited for, their workers are killed (their rows are not stored, so nothing is half done).
            kill_workers(others)
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown()


def _dask(units: list[tuple], workers: int, scheduler: str | None) -> Iterator[list[dict]]:
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError as exc:
        raise UsageError(f"--executor dask needs dask[distributed] ({exc}); install it or use --executor local") from None
    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise UsageError(f"cannot reach the Dask scheduler at {scheduler} ({exc.__class__.__name__}); check --scheduler tcp://HOST:PORT") from None
        cluster = None
    else:
        from distributed import LocalCluster

        cluster = LocalCluster(n_workers=max(1, workers), threads_per_worker=1, host="127.0.0.1", dashboard_address=None)
        client = Client(cluster)
    try:
        futures = [client.submit(run_chunk, *unit, pure=False) for unit in units]
        for future in dask_completed(futures):
            yield future.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
