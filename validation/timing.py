"""Frame times a person can trust: enough repeats for a stated confidence, ties called ties.

A point's time is the median of its timed frames, with a distribution-free confidence interval
for the median: the order statistics ``[x_(l), x_(u)]`` with ``l = n + 1 - u`` the widest
symmetric pair whose binomial coverage ``P(l <= B < u)``, ``B ~ Bin(n, 1/2)``, is at least
``CONFIDENCE`` (95 %), which needs n >= 6; with fewer frames the interval is ``[min, max]`` and
its coverage ``1 - 2^(1-n)`` is said (75 % at n = 3). No assumption on the shape of the
distribution (frame times are skewed: a loaded machine adds long frames, never short ones).

:func:`measure` times frames until the interval's half-width is within ``rel_ci`` of the
median (after ``min_repeats``), or ``max_repeats`` frames, or ``budget_s`` seconds of timed
frames, and says which of these stopped it (``STOPS``). Two points whose intervals overlap are
a tie (:func:`tie`): neither is reported faster. :func:`summary` states whether a point met
the criterion (``met``: at least 6 frames and a half-width within ``rel_ci``).
"""
from __future__ import annotations

import math
import time

import numpy as np

CONFIDENCE = 0.95
MIN_FRAMES = 6           # the fewest frames with a 95 % interval of the median
# why measure() stopped: the interval was tight, the frame cap, the time budget, or a fixed
# count (max_repeats = min_repeats: no criterion tried)
STOPS = ("interval", "max_repeats", "budget", "fixed")


def _coverage(n: int, l: int) -> float:
    """P(x_(l) <= median < x_(n+1-l)) for 1-based l: P(l <= B <= n - l), B ~ Bin(n, 1/2)."""
    return sum(math.comb(n, k) for k in range(l, n - l + 1)) / 2.0 ** n


def median_ci(ms, confidence: float = CONFIDENCE) -> tuple[float, float, float]:
    """(low, high, coverage) of the order-statistic confidence interval of the median."""
    x = np.sort(np.asarray(ms, np.float64))
    n = len(x)
    if n == 0:
        return math.nan, math.nan, 0.0
    if n == 1:
        return float(x[0]), float(x[0]), 0.0
    best = 1
    for l in range(1, n // 2 + 1):
        if _coverage(n, l) >= confidence:
            best = l
        else:
            break
    return float(x[best - 1]), float(x[n - best]), _coverage(n, best)


def summary(ms, confidence: float = CONFIDENCE, rel_ci: float | None = None,
            stop: str | None = None) -> dict:
    """Median, quartiles, confidence interval of the median (with its coverage), count; with
    ``rel_ci``: the interval's half-width relative to the median and whether it met the
    criterion (``met``); ``stop``: what ended the measurement (``STOPS``)."""
    x = np.asarray(ms, np.float64)
    lo, hi, cov = median_ci(x, confidence)
    q1, q3 = (np.percentile(x, [25, 75]) if len(x) else (math.nan, math.nan))
    med = float(np.median(x)) if len(x) else math.nan
    out = {"ms": med, "q1": float(q1), "q3": float(q3), "ci": [lo, hi],
           "coverage": cov, "n": int(len(x))}
    if rel_ci is not None:
        half = (hi - lo) / 2 / med if med > 0 else math.inf
        out.update(rel_half_width=float(half), rel_ci=float(rel_ci),
                   met=bool(len(x) >= MIN_FRAMES and half <= rel_ci))
    if stop is not None:
        out["stop"] = stop
    return out


def tie(a: dict, b: dict) -> bool:
    """Two time summaries whose confidence intervals overlap: the difference is within noise."""
    return a["ci"][0] <= b["ci"][1] and b["ci"][0] <= a["ci"][1]


def measure(frame, warmup: int = 1, min_repeats: int = 5, max_repeats: int = 25,
            rel_ci: float = 0.05, budget_s: float = 2.0):
    """(last image, all ms, stop) of ``frame() -> (image, ms)``: warm-up frames, then timed
    frames until the median's interval is tight enough or a cap is reached (module
    docstring); ``stop`` says which (``STOPS``)."""
    img = None
    for _ in range(warmup):
        img, _ = frame()
    ms = []
    t0 = time.perf_counter()
    while True:
        img, t = frame()
        ms.append(float(t))
        n = len(ms)
        if n >= max(min_repeats, MIN_FRAMES):
            lo, hi, _ = median_ci(ms)
            if (hi - lo) / 2 <= rel_ci * float(np.median(ms)):
                return img, ms, "interval"
        if n >= max(1, max_repeats):
            return img, ms, "fixed" if max_repeats <= min_repeats else "max_repeats"
        if n >= min_repeats and time.perf_counter() - t0 >= budget_s:
            return img, ms, "budget"
