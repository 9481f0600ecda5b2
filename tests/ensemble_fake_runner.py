"""A stand-in for sootdem_cli.modes.run_deck in the sweep tests: fast, picklable, deterministic.

Its summary numbers are a function of the deck's values and seed only, so two executors given the same
runs must produce identical summary.json files. A deck with contact.mu_t == 0.5 fails on purpose (0.25: after writing
a "failed" summary.json, as the real driver does; 0.75: the worker process dies); the
environment variable FAKE_RUNNER_SLEEP (seconds) slows every run down, so that a sweep can be killed
part way through. Every call appends a line to OUTDIR/calls.txt, so tests can count executions.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np


def run(deck, outdir, quiet=False, argv=None):
    outdir = Path(outdir)
    with open(outdir / "calls.txt", "a", encoding="utf-8") as fh:
        fh.write(f"{os.getpid()}\n")
    delay = float(os.environ.get("FAKE_RUNNER_SLEEP", "0") or 0)
    if delay:
        time.sleep(delay)
    if deck.get("contact", "mu_t") == 0.5:
        raise RuntimeError("synthetic failure for mu_t = 0.5")
    if deck.get("contact", "mu_t") == 0.75:
        os._exit(3)  # a crash that takes the worker process down (segfault, OOM killer)
    if deck.get("contact", "mu_t") == 0.25:
        # As the real driver does: an intermediate summary first, then the failure's own summary.
        for status in ("running", "failed"):
            with open(outdir / "summary.json", "w", encoding="utf-8") as fh:
                json.dump({"status": status, "message": "blew up at step 7"}, fh)
        raise RuntimeError("non-finite state at step 7")
    seed = int(deck.get("run", "rng_seed"))
    k_n = float(deck.get("contact", "k_n"))
    f_coat = float(deck.get("coating", "f_coat_max", 0.0))
    agg = Path(deck.get("aggregate", "path")).name
    rng = np.random.default_rng([seed, int(k_n), int(f_coat * 1e15), sum(agg.encode())])
    summary = {
        "mode": deck.mode,
        "variant": deck.variant,
        "status": "completed",
        "n_particles": 10 + seed,
        "rng_seed": seed,
        "wall_time_s": 0.0,
        "energies": {"kinetic": float(rng.random() * 1e-18)},
        "results": {
            "morphology_final": {
                "coordination_number": 2.0 + k_n * 1e-4 + 0.1 * float(rng.standard_normal()),
                "convexity_3d": float(rng.random()),
                "convexity_2d_mean": float(rng.random()),
                "radius_of_gyration": 5e-8 * (1 + float(rng.random())),
            },
            "aggregate": agg,
        },
        "active_effects": ["contact", "coating"],
    }
    with open(outdir / "summary.json", "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=1)
    return summary



def thread_runner(deck, outdir, quiet=False, argv=None):
    """A run that reports what its worker's libraries were told about threads (the oversubscription test)."""
    from sootdem_cli.ensemble.worker_env import THREAD_VARIABLES

    report = {name: os.environ.get(name) for name in THREAD_VARIABLES}
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        report["blas_threads"] = None
    else:
        report["blas_threads"] = sorted({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})
    import numba

    report["numba_threads"] = numba.config.NUMBA_NUM_THREADS
    summary = {"status": "completed", "threads_report": report}
    (Path(outdir) / "summary.json").write_text(json.dumps(summary), encoding="utf-8")
    return summary
