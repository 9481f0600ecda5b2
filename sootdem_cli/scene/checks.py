"""Checks a scene must pass before the engine starts: a start that can only blow up is refused at once."""

from __future__ import annotations

import numpy as np

from sootdem_cli.errors import DeckError

# Largest initial overlap accepted, relative to the smaller radius. A contact overlapping by 10 % of
# r = 14 nm stores k delta^2 / 2 = 1e-14 J at k = 1e4 N/m: enough to throw the pair apart at ~1 km/s.
MAX_START_OVERLAP = 0.10


def check_start_overlaps(x: np.ndarray, radius: np.ndarray, limit: float = MAX_START_OVERLAP, file=None):
    """Refuse primaries that start overlapping by more than ``limit`` of the smaller radius (naming them)."""
    if len(x) < 2:
        return
    from scipy.spatial import cKDTree

    pairs = cKDTree(x).query_pairs(2.0 * float(radius.max()), output_type="ndarray")
    if len(pairs) == 0:
        return
    d = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    rel = (radius[pairs[:, 0]] + radius[pairs[:, 1]] - d) / np.minimum(radius[pairs[:, 0]], radius[pairs[:, 1]])
    bad = np.nonzero(rel > limit)[0]
    if len(bad) == 0:
        return
    worst = bad[np.argsort(rel[bad])[::-1][:3]]
    listed = ", ".join(f"{pairs[k, 0]} and {pairs[k, 1]} ({100 * rel[k]:.1f} %)" for k in worst)
    raise DeckError(f"{len(bad)} pair(s) of primaries overlap by more than {100 * limit:.0f} % of the smaller radius "
                    f"at the start, e.g. {listed}: the contact springs would throw them apart at km/s",
                    file=file, key="aggregate.path",
                    fix="separate them in the aggregate file (neck.remove_gaps = true only closes gaps and overlaps "
                        "below neck.d_crit)")
