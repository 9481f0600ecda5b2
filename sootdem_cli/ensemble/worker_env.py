"""The environment of a local sweep's worker processes, set before the worker imports anything heavy.

This module imports nothing but ``os``: a spawned worker imports it (to call :func:`init_worker`) before
numpy, numba or scipy, so the thread counts below are read by the libraries when they load. Importing them
later would be too late for OpenBLAS (it sizes its thread pool when numpy loads) and, with numpy already in,
for anything imported on the way.
"""

from __future__ import annotations

import os

#: numba's engine threads, OpenMP (numba's omp layer, GNU libgomp), OpenBLAS and MKL (numpy, scipy).
THREAD_VARIABLES = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def worker_threads(cores: int, jobs: int) -> int:
    """Threads each of ``jobs`` concurrent workers may use on ``cores`` cores: at least one, and never more
    than the worker's share, so that jobs >= cores gives one engine thread per job (no oversubscription)."""
    return max(1, int(cores) // max(1, int(jobs)))


def init_worker(threads: int | None) -> None:
    """Give this worker ``threads`` threads in every library that starts threads of its own.

    A variable the user has set explicitly (in the environment the sweep was started from) is kept.
    """
    if not threads:
        return
    for name in THREAD_VARIABLES:
        if name not in os.environ:
            os.environ[name] = str(int(threads))
