"""sootdem: discrete element simulation of soot aggregate mechanics.

Importing the package points numba's on-disk cache at a folder named by a hash of the package's own
sources, so that a changed kernel never runs stale machine code cached for an older version of another
module (numba's cache only checks the file of the function it compiles).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

__version__ = "0.1.0"


def _source_hash() -> str:
    root = Path(__file__).resolve().parent
    digest = hashlib.sha1()
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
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
