"""The compilation options every engine kernel shares: ``@njit(**KERNEL)``.

- ``cache=True``: the machine code is kept on disk between runs (cached start-up 0.8 s instead of about a minute).
- ``error_model="numpy"``: a float division by zero gives inf or NaN, which the time loop's non-finite check
  reports with the primary and the step, instead of numba's default per-division test that raises
  ZeroDivisionError from compiled code. The test is a branch in every division of the hot kernels; dropping
  it took the neck kernel from 70 to 55 ns per neck with bit-identical results (benchmarks, 2026-12-14).
- ``fastmath={"contract"}``: a * b + c may be fused into one multiply-add (one rounding instead of two). Only
  round-off changes (and it gets smaller); every other IEEE rule stays, NaN and inf included, which the
  non-finite check needs. The neck kernel went from 55 to 45 ns per neck (2026-12-14). Results are reproducible
  on one machine (resume and ensembles are bit for bit) but not across CPUs with and without FMA units.
"""

KERNEL = {"cache": True, "error_model": "numpy", "fastmath": {"contract"}}

# The books of a step (ledger, counters, the tip's filter and force record), compiled on their own without
# contraction and never inlined by numba: whether a * b + c is fused depends on the code around it, and the
# books are written from two executors (the serial loop and the threads of loop.team_steps) that must give
# the same bits; fused there, the ledger differed in its last bit between them. Once a step, so speed is moot.
BOOKS = {"cache": True, "error_model": "numpy"}
