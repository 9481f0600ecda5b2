"""Throughput of the reference's deposition and AFM example scenes (150 primaries; dt 5e-14, r_verlet 42 nm)
against the C++ reference's figures on this machine (2 threads: 3.09 M and 1.99 M particle-steps/s).

Run: `.venv/bin/python benchmarks/scenes.py`. Numbers are printed, not asserted.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from engine import R, example_aggregate, throughput  # noqa: E402

REFERENCE_2_THREADS = {"deposition": 3.09e6, "afm": 1.99e6}
# The cheapest setting of each example that `sootdem study` found inside the noise floor, at the deck's dt
# (docs/accuracy.md, the split ladder, 2026-12-18): every observable's error no larger than the deck's dt
# alone gives it (the row "dt deck"), the ledger's balance error below 1e-4.
CHEAPEST = {
    "restructuring": ["run.soft_interval=20", "run.soft_split=1.4e-09"],
    "deposition": ["run.soft_interval=20", "run.soft_split=3.5e-09"],
    "afm": ["run.soft_interval=20", "run.soft_split=3.5e-09"],
}
SURFACE = {"A": 1e-19, "h0": 1e-9}


def scenes(soft_interval=1):
    from sootdem_cli.scene.build import make_scene
    from sootdem_cli.scene.geometry import substrate_triangles, tip_triangles
    from sootdem_cli.scene.necks import insert_necks, remove_gaps

    x = example_aggregate()
    r = np.full(len(x), R)
    x, _ = remove_gaps(x, r, 1e-9)
    x = x - x.mean(axis=0)
    x[:, 2] += 1.1 * R - x[:, 2].min()
    necks = insert_necks(x, r, 1e-9).necks
    base = {"run": {"dt": 5e-14, "r_verlet": 42e-9, "soft_interval": soft_interval}, "contact": {}, "neck": {}, "vdw": {"A": 1e-19, "h0": 1e-9},
            "substrate": dict(SURFACE)}
    v = np.zeros_like(x)
    v[:, 2] = -1.0
    yield "deposition", make_scene(base, x, r, v=v, necks=necks, substrate_tris=substrate_triangles(7e-7))
    top = int(np.argmax(x[:, 2]))
    apex = x[top] + [0.0, 0.0, 1.5 * R]
    keep = necks[np.sort(np.random.default_rng(0).permutation(len(necks))[: int(0.98 * len(necks))])]
    afm = {**base, "tip": {"A": 1e-18, "h0": 1e-9}}
    scene = make_scene(afm, x, r, necks=keep, substrate_tris=substrate_triangles(7e-7),
                       tip_tris=tip_triangles(apex, R), tip_apex_z=apex[2])
    yield "afm", scene


def examples_at_cheapest(cheapest: dict, reference: dict) -> None:
    """The bundled examples run as a user runs them (`sootdem run`, 2 threads allowed, the deck's t_tot) at the
    cheapest setting that `sootdem study` found inside the noise floor, and at exact physics back to back: the
    stepping rate and the energy ledger's balance error from each run's summary.json."""
    import json
    import os
    import shutil
    import subprocess
    import tempfile

    print("  the examples at the cheapest setting `sootdem study` found inside the noise floor (docs/accuracy.md); "
          "`sootdem run`, the deck's t_tot; target >= 10x the C++ reference on 2 threads:")
    with tempfile.TemporaryDirectory() as tmp:
        inputs = Path(tmp) / "inputs"
        shutil.copytree(ROOT / "inputs", inputs, ignore=shutil.ignore_patterns("studies", "deposit_example"))
        env = dict(os.environ)
        env.pop("PYTHONDONTWRITEBYTECODE", None)  # as an installed package runs (benchmarks/end_to_end.py)
        for name, deck in (("deposition", "deposit_example"), ("restructuring", "restructure_example"),
                           ("afm", "afm_example")):
            for label, settings in (("exact", []), ("cheapest", cheapest[name])):
                # The AFM example starts from the deposition example's output: the exact run writes it.
                out = inputs / deck if label == "exact" else Path(tmp) / f"{deck}_{label}"
                cmd = [sys.executable, "-m", "sootdem_cli", "run", str(inputs / f"{deck}.toml"), "-o", str(out),
                       "--quiet", "--overwrite"] + [a for s in settings for a in ("--set", s)]
                res = subprocess.run(cmd, env=env, capture_output=True, text=True)
                if res.returncode != 0:
                    print(f"    {name:<13} {label:<9} failed (exit {res.returncode}): {res.stderr.strip()[-300:]}")
                    continue
                summary = json.loads((out / "summary.json").read_text())
                rate = summary["particle_steps_per_s"]
                ref = reference[name]
                print(f"    {name:<13} {label:<9} {' '.join(settings) or 'run.soft_interval=1':<42} {rate / 1e6:6.2f} M "
                      f"particle-steps/s, {summary['threads']} thread(s); ledger balance error "
                      f"{summary['energy_balance_error']:.1e}; x{rate / ref:.1f} the reference "
                      f"({rate / (10 * ref):.2f} of the 10x target)", flush=True)


def main():
    examples_at_cheapest(CHEAPEST, {"restructuring": 2.65e6, **REFERENCE_2_THREADS})
    print("  target: >= 10x the C++ reference on 2 threads (deposition >= 30.9 M, AFM >= 19.9 M particle-steps/s)")
    for k in (1, 10, 20):
        for name, scene in scenes(k):
            ref = REFERENCE_2_THREADS[name]
            for threads in ((1, 2) if k == 1 else (2,)):
                rate, sim = throughput(scene, threads, seconds=2.0)
                label = "exact" if k == 1 else f"run.soft_interval = {k}"
                print(f"  {name:<11} {label:<22} {threads} thread(s) allowed, {sim.threads} used: {rate / 1e6:6.2f} M "
                      f"particle-steps/s (C++ reference, 2 threads: {ref / 1e6:.2f} M: x{rate / ref:.1f}; "
                      f"{rate / (10 * ref):.2f} of the target)")
            if k == 1:
                print(f"  {'':<11} effects: {', '.join(scene.active_effects())}")


if __name__ == "__main__":
    main()
