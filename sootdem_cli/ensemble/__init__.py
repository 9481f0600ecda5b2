"""Ensembles: parameter sweeps over a base deck, run on a local process pool or a Dask cluster, and the
collection of their summaries into one table with the statistics the papers report.

Layers: ``sweep`` (the sweep file, expansion into runs, the SWEEPDIR layout) -> ``executors`` (running
the runs, resumable) -> ``collect`` (table and statistics); ``commands`` holds the two click commands.
"""

from sootdem_cli.ensemble.sweep import Run, Sweep, SweepSpec, expand, load_sweep, prepare

__all__ = ["Run", "Sweep", "SweepSpec", "expand", "load_sweep", "prepare"]
