"""sootdem: discrete element simulation of soot aggregate mechanics.

Importing the package points numba's on-disk cache at a folder named by a hash of the sources that numba
compiles (the engine package and every module that imports numba), so that a changed kernel never runs stale
machine code cached for an older version of another module (numba's cache only checks the file of the
function it compiles), while a change anywhere else (the CLI, a writer, a check) keeps the cache.
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

__version__ = "0.1.0"


def _source_hash() -> str:
    root = Path(__file__).resolve().parent
    digest = hashlib.sha1()
    imports_numba = re.compile(rb"^\s*(from numba\b|import numba\b)", re.M)
    for path in sorted(root.rglob("*.py")):
        name = path.relative_to(root)
        text = path.read_bytes()
        if name.parts[0] != "engine" and not imports_numba.search(text):
            continue
        digest.update(str(name).encode())
        digest.update(text)
    return digest.hexdigest()[:16]


def _configure_numba_cache() -> None:
    if "NUMBA_CACHE_DIR" in os.environ:
        return
    base = Path(os.environ.get("SOOTDEM_CACHE_HOME", Path.home() / ".cache" / "sootdem"))
    os.environ["NUMBA_CACHE_DIR"] = str(base / f"numba-{__version__}-{_source_hash()}")


_configure_numba_cache()
# OpenMP threads that spin while waiting ruin throughput as soon as the cores are shared (a sweep, a busy
# machine: measured 3x slower than one thread); sootdem only goes parallel for large systems, whose steps
# are long enough that waking sleeping threads costs nothing measurable.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# ... but a thread that sleeps at once between two parallel regions of the same step takes 100-350 us to wake
# on this project's machines (measured 2026-12-15), several times a step. Spinning about a millisecond before
# sleeping (GNU OpenMP honours an explicit spin count under the passive policy) keeps the workers awake inside
# the time loop and lets them sleep when it ends: 10^4 primaries on 2 threads 4.88 -> 9.06 M particle-steps/s,
# 10^5 5.99 -> 8.13 M; with a CPU hog on the other core, 4.69 (passive) against 4.56 M (no collapse).
os.environ.setdefault("GOMP_SPINCOUNT", "1000000")
# numpy's linear algebra here is small (the time-step check's Lanczos, 3 x 3 rotations): OpenBLAS's thread pool
# only wakes threads that compete for the shared cores, which made a 40 x 40 eigh take 23 ms instead of 0.25 ms
# and the check of a 150-primary scene 140-270 ms instead of 35-52 ms (2-core machine under load, 2026-12-18).
# Set before numpy is imported; a process that imported numpy first keeps its own setting.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
