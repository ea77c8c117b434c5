"""Thread counts of worker processes.

numpy's BLAS (OpenBLAS here) and OpenMP runtimes read their thread count from the environment once,
when they load, and default to one thread per core.  A pool with one worker process per core then
runs cores x cores threads, and OpenBLAS's idle threads spin: the simulator's two workers on this
2-core machine rendered no faster than one process (31 s against 28 s for 220 frames), and 1.8x
faster with one BLAS thread each (17.7 s).  Worker processes must therefore be started with these
variables set; setting them inside a worker is too late (numpy is loaded by the time its
initializer runs)."""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Iterator

#: the variables numpy's BLAS and OpenMP runtimes read when they load
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")


@contextmanager
def single_threaded_children() -> Iterator[None]:
    """Processes started inside the block get one BLAS/OpenMP thread each; this process's environment
    is restored afterwards (its own numpy is already loaded and unaffected)."""
    saved = {k: os.environ.get(k) for k in THREAD_VARS}
    os.environ.update({k: "1" for k in THREAD_VARS})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
