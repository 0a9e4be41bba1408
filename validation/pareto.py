"""Pareto fronts of (time, error) points: the knob settings worth having.

A point p dominates q when p is no slower and no less accurate, and strictly better in one of
the two. The front is the set of non-dominated points, sorted by time (then error: along the
front error strictly decreases as time increases). Exact duplicates are all kept, so equal
settings are not lost. Non-finite points (failed renders) are never on the front.
"""
from __future__ import annotations

import numpy as np


def front(ms, err) -> np.ndarray:
    """Indices of the Pareto-optimal points (minimise both), in increasing time."""
    ms = np.asarray(ms, np.float64).ravel()
    err = np.asarray(err, np.float64).ravel()
    if ms.shape != err.shape:
        raise ValueError("ms and err must have the same length")
    ok = np.nonzero(np.isfinite(ms) & np.isfinite(err))[0]
    order = ok[np.lexsort((err[ok], ms[ok]))]          # by time, ties by error
    keep, best = [], np.inf
    for i in order:
        if err[i] < best:
            keep.append(i)
            best = err[i]
        elif keep and err[i] == err[keep[-1]] and ms[i] == ms[keep[-1]]:
            keep.append(i)                              # exact duplicate of a front point
    return np.asarray(keep, np.int64)


def dominated(ms, err) -> np.ndarray:
    """Boolean mask: True where a point is not on the front."""
    mask = np.ones(len(np.asarray(ms).ravel()), bool)
    mask[front(ms, err)] = False
    return mask


def fastest_reaching(ms, err, target: float):
    """Index of the fastest point whose error is <= target, or None."""
    ms = np.asarray(ms, np.float64).ravel()
    err = np.asarray(err, np.float64).ravel()
    ok = np.nonzero(np.isfinite(ms) & np.isfinite(err) & (err <= target))[0]
    return None if not len(ok) else int(ok[np.argmin(ms[ok])])


def knee(ms, err, tol: float = 0.1, tie=None, err_tie: float = 0.02):
    """The knee of a front: index of the cheapest point whose error is within ``tol`` of the
    best error (err <= (1 + tol) min err); ``tie(i, j)``: True where two points' times are
    within noise, and then a tied point with a clearly lower error (below the cheapest's by
    more than ``err_tie``, relative) is taken, the lowest such error first. Errors within
    ``err_tie`` are a tie too, and a tie in both goes to the faster median: a slower setting
    must buy a visible gain. None when no point is finite. The point is on the front unless a
    tie moved it."""
    ms = np.asarray(ms, np.float64).ravel()
    err = np.asarray(err, np.float64).ravel()
    ok = np.nonzero(np.isfinite(ms) & np.isfinite(err))[0]
    if not len(ok):
        return None
    best = err[ok].min()
    good = [int(i) for i in ok if err[i] <= (1 + tol) * best]
    i = min(good, key=lambda k: (ms[k], err[k], k))
    if tie is not None:
        better = [j for j in good if j != i and tie(i, j) and err[j] * (1 + err_tie) < err[i]]
        if better:
            i = min(better, key=lambda k: (err[k], ms[k], k))
    return i
