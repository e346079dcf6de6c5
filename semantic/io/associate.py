"""One-to-one nearest-timestamp association, as TUM RGB-D's ``associate.py`` does it."""

from __future__ import annotations

import numpy as np


def associate(t_a: np.ndarray, t_b: np.ndarray, max_difference: float) -> np.ndarray:
    """(K, 2) index pairs (i, j) with |t_a[i] - t_b[j]| <= max_difference, sorted by i.

    Candidate pairs are taken greedily by increasing time difference, each index at most once,
    exactly like TUM's script. Both inputs must be sorted.
    """
    t_a = np.asarray(t_a, dtype=np.float64)
    t_b = np.asarray(t_b, dtype=np.float64)
    if len(t_a) == 0 or len(t_b) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    # Candidate window, widened by a few ulps: ``t_b >= t_a - d`` and ``|t_a - t_b| <= d`` round
    # differently in floating point, so the window is only a superset and the computed
    # difference decides (as it does in the brute-force original).
    pad = 4 * np.spacing(np.maximum(np.abs(t_a), max_difference))
    lo = np.searchsorted(t_b, t_a - max_difference - pad, side="left")
    hi = np.searchsorted(t_b, t_a + max_difference + pad, side="right")
    counts = hi - lo
    ia = np.repeat(np.arange(len(t_a)), counts)
    offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    ib = np.repeat(lo, counts) + offsets
    diff = np.abs(t_a[ia] - t_b[ib])
    keep = diff <= max_difference
    ia, ib, diff = ia[keep], ib[keep], diff[keep]
    order = np.argsort(diff, kind="stable")
    used_a = np.zeros(len(t_a), bool)
    used_b = np.zeros(len(t_b), bool)
    pairs = []
    for k in order:  # candidates are few per frame: a plain greedy pass is cheapest
        i, j = ia[k], ib[k]
        if not used_a[i] and not used_b[j]:
            used_a[i] = used_b[j] = True
            pairs.append((int(i), int(j)))
    pairs.sort()
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)
