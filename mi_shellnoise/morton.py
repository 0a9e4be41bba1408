"""Morton (Z-curve) order: integer coordinates interleaved bit by bit, so that points near
each other in space get codes near each other. The renderers use it for memory locality
(Gaussians in ``mitsuba.grid.spatial_order``, pixels in ``ShellNoisePath._packet_order``)
and ``shellnoise bench walk`` to sort rays."""
from __future__ import annotations

import numpy as np


def interleave(q: np.ndarray, bits: int) -> np.ndarray:
    """(N,) uint64 codes of non-negative integer coordinates q (N, k), ``bits`` per axis:
    bit b of axis a lands at position k b + a."""
    q = np.asarray(q, np.uint64)
    k = q.shape[1]
    out = np.zeros(len(q), np.uint64)
    for b in range(bits):
        for a in range(k):
            out |= ((q[:, a] >> np.uint64(b)) & np.uint64(1)) << np.uint64(k * b + a)
    return out


def codes(p: np.ndarray, bits: int = 10) -> np.ndarray:
    """Morton codes of points (N, k) quantized to 2^bits steps of their bounding cube (one
    scale for every axis: cells of the code are cubes)."""
    p = np.asarray(p, np.float64)
    lo = p.min(0)
    q = (p - lo) / max(float(np.ptp(p, 0).max()), 1e-30) * ((1 << bits) - 1)
    return interleave(q.astype(np.uint64), bits)
