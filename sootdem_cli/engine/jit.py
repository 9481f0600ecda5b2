"""The compilation options every engine kernel shares: ``@njit(**KERNEL)``.

- ``cache=True``: the machine code is kept on disk between runs (cached start-up ~0.6 s instead of ~45 s).
- ``error_model="numpy"``: a float division by zero gives inf or NaN, which the time loop's non-finite check
  reports with the primary and the step, instead of numba's default per-division test that raises
  ZeroDivisionError from compiled code. The test is a branch in every division of the hot kernels; dropping
  it took the neck kernel from 70 to 55 ns per neck with bit-identical results (benchmarks, 2026-12-14).
"""

KERNEL = {"cache": True, "error_model": "numpy"}
