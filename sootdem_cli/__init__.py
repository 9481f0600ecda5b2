"""sootdem: discrete element simulation of soot aggregate mechanics.

Importing the package points numba's on-disk cache at a folder named by a hash of the sources that numba
compiles (the engine package and every module that imports numba), so that a changed kernel never runs stale
machine code cached for an older version of another module (numba's cache only checks the file of the
function it compiles), while a change anywhere else (the CLI, a writer, a check) keeps the cache.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import sys
from pathlib import Path

__version__ = "0.1.0"


def _source_hash() -> str:
    root = Path(__file__).resolve().parent
    digest = hashlib.sha1()
    imports_numba = re.compile(rb"^\s*(from numba\b|import numba\b)", re.M)
    for path in sorted(root.rglob("*.py")):
        name = path.relative_to(root)
        text = path.read_bytes()
        # The substring test first: the regex over every file was most of this function's 17 ms a process.
        if name.parts[0] != "engine" and not (b"numba" in text and imports_numba.search(text)):
            continue
        digest.update(str(name).encode())
        digest.update(text)
    return digest.hexdigest()[:16]


def _configure_numba_cache() -> None:
    if "NUMBA_CACHE_DIR" in os.environ:
        return
    base = Path(os.environ.get("SOOTDEM_CACHE_HOME", Path.home() / ".cache" / "sootdem"))
    os.environ["NUMBA_CACHE_DIR"] = str(base / f"numba-{__version__}-{_source_hash()}")


def _spare_scipy_linalg() -> None:
    """Load scipy.linalg.cython_blas on its own, so that numba's first compile or cache load does not import the
    whole scipy.linalg package.

    numba's CPU target loads numba.np.arraymath the first time it compiles or loads a function, and that module
    checks for a BLAS at import by importing scipy.linalg.cython_blas; Python imports the parent package first,
    and scipy.linalg's package (with scipy._lib's array-API layer and its docstring parsing) took 0.15-0.2 s
    of CPU of every run's set-up, though no sootdem kernel calls a BLAS (measured 2026-12-18, 2-core VM).
    The extension module itself needs nothing of its package (20-30 ms); numba would call its C functions, and
    scipy.linalg still imports as usual when something asks for it. Anything unexpected leaves the import
    to numba as before.
    """
    name = "scipy.linalg.cython_blas"
    if name in sys.modules or "scipy.linalg" in sys.modules:
        return
    try:
        import importlib.machinery
        import importlib.util

        scipy_spec = importlib.util.find_spec("scipy")
        if scipy_spec is None or not scipy_spec.submodule_search_locations:
            return
        folders = [os.path.join(folder, "linalg") for folder in scipy_spec.submodule_search_locations]
        spec = importlib.machinery.PathFinder.find_spec("cython_blas", folders)
        if spec is None or not isinstance(spec.loader, importlib.machinery.ExtensionFileLoader):
            return
        spec.name = name
        spec.loader = importlib.machinery.ExtensionFileLoader(name, spec.origin)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
    except Exception:
        return


class _BeforeNumba:
    """Runs _spare_scipy_linalg when numba is first imported (a command that never imports numba, such as
    ``sootdem --help``, loads neither numpy nor scipy), then leaves the import system."""

    @classmethod
    def find_spec(cls, name, path=None, target=None):
        if name == "numba":
            with contextlib.suppress(ValueError):
                sys.meta_path.remove(cls)
            _spare_scipy_linalg()
        return None


def _spare_scipy_linalg_before_numba() -> None:
    if "numba.np.arraymath" in sys.modules:
        return
    if "numba" in sys.modules:
        _spare_scipy_linalg()
    elif _BeforeNumba not in sys.meta_path:
        sys.meta_path.insert(0, _BeforeNumba)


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
_spare_scipy_linalg_before_numba()
