"""Strands of a noise as explicit curves: what a production renderer's hair primitive takes.

A volumetric Gaussian elongated along one axis is a strand segment: the segment runs along its
long axis ``a`` (``long_axis``: the largest of M diag(s), root to tip for shell kernels, whose
frames have +z along the normal) from ``mean - L s_long a`` to ``mean + L s_long a``
(``length_sigmas`` L = 2 by default: 95 % of the Gaussian's mass lies between), with radius
``radius_scale sqrt(s_mid s_min)`` (the cross-section's geometric-mean standard deviation;
a sheet, s_min = 0, gets s_mid / 2). The Gaussians of one impulse (a kernel of several
Gaussians along an axis, like the fur bunny's root and tip) are chained into one curve when
consecutive ones, ordered along the first one's axis, are parallel within 30 degrees and the
next mean lies within a segment length of the previous segment's line; otherwise the curve
breaks. A curve's polyline is [first start, the means, last end] with the radii of the
Gaussians they belong to.

File format (Mitsuba 3's ``bsplinecurve`` and ``linearcurve`` shapes): one control point
``x y z radius`` per line, a blank line between curves. A ``bsplinecurve`` (uniform cubic
B-spline) does not pass through its end control points, so each polyline gets a phantom point
at each end (2 P_0 - P_1 and 2 P_n - P_(n-1)): the curve then starts and ends exactly at the
polyline's ends.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .model.gaussian import GaussianSet

KINDS = ("bspline", "linear")


@dataclass
class Curves:
    """Polylines: ``points`` (P, 3), ``radius`` (P,), ``start`` (C + 1,) offsets into them."""

    points: np.ndarray
    radius: np.ndarray
    start: np.ndarray

    def __len__(self):
        return len(self.start) - 1

    @property
    def counts(self) -> np.ndarray:
        return np.diff(self.start)

    def control_points(self, kind: str = "bspline"):
        """(points, radius, start) as the file holds them: bspline adds the phantom ends."""
        if kind == "linear":
            return self.points, self.radius, self.start
        if kind != "bspline":
            raise ValueError(f"curve kind: expected one of {KINDS}, got {kind!r}")
        n = self.counts
        first, last = self.start[:-1], self.start[1:] - 1
        pre = 2 * self.points[first] - self.points[first + 1]
        post = 2 * self.points[last] - self.points[last - 1]
        out_start = self.start + 2 * np.arange(len(self.start))
        P = np.empty((len(self.points) + 2 * len(n), 3))
        R = np.empty(len(P))
        body = np.ones(len(P), bool)
        body[out_start[:-1]] = False
        body[out_start[1:] - 1] = False
        P[body], R[body] = self.points, self.radius
        P[out_start[:-1]], R[out_start[:-1]] = pre, self.radius[first]
        P[out_start[1:] - 1], R[out_start[1:] - 1] = post, self.radius[last]
        return P, R, out_start


def long_axis(gs: GaussianSet):
    """(unit long axis (N, 3), long scale (N,), cross-section radius scale (N,))."""
    ms = gs.frame * gs.scale[:, None, :]
    ln = np.linalg.norm(ms, axis=1)                       # length of each scaled axis
    order = np.argsort(-ln, axis=1)
    idx = np.arange(len(gs))
    a = ms[idx, :, order[:, 0]]
    s_long, s_mid, s_min = (ln[idx, order[:, k]] for k in range(3))
    cross = np.where(s_min > 0, np.sqrt(s_mid * s_min), 0.5 * s_mid)
    return a / np.maximum(s_long, 1e-300)[:, None], s_long, cross


def strands(gs: GaussianSet, length_sigmas: float = 2.0, radius_scale: float = 1.0,
            max_angle_deg: float = 30.0) -> Curves:
    """The curves of a Gaussian set (module docstring: segments, radii, chaining)."""
    if not (length_sigmas > 0 and radius_scale > 0):
        raise ValueError("length_sigmas and radius_scale must be positive")
    n = len(gs)
    if n == 0:
        return Curves(np.zeros((0, 3)), np.zeros(0), np.zeros(1, np.int64))
    a, s_long, cross = long_axis(gs)
    imp = np.asarray(gs.impulse, np.int64)
    # order: by impulse, then along the axis of the impulse's first Gaussian
    first = np.full(imp.max() + 1, -1, np.int64)
    first[imp[::-1]] = np.arange(n)[::-1]
    ref = a[first[imp]]
    proj = np.sum(gs.mean * ref, axis=1)
    order = np.lexsort((proj, imp))
    a, s_long, cross = a[order], s_long[order], cross[order]
    mean, imp, ref = gs.mean[order], imp[order], ref[order]
    a = np.where(np.sum(a * ref, axis=1, keepdims=True) < 0, -a, a)    # one sense per impulse
    half = length_sigmas * s_long
    # chain j -> j+1: same impulse, parallel axes, next mean near the line of segment j
    same = imp[1:] == imp[:-1]
    par = np.sum(a[1:] * a[:-1], axis=1) > np.cos(np.radians(max_angle_deg))
    dv = mean[1:] - mean[:-1]
    along = np.sum(dv * a[:-1], axis=1)
    off = np.linalg.norm(dv - along[:, None] * a[:-1], axis=1)
    near = (off < half[:-1]) & (along > 0) & (along < 2 * (half[:-1] + half[1:]))
    link = same & par & near
    new_curve = np.concatenate([[True], ~link])          # Gaussian j starts a curve
    cid = np.cumsum(new_curve) - 1
    C = cid[-1] + 1
    is_first = new_curve
    is_last = np.concatenate([~link, [True]])
    # points per curve: one per Gaussian (its mean) + the start of the first + the end of the last
    npts = np.bincount(cid, minlength=C) + 2
    start = np.concatenate([[0], np.cumsum(npts)])
    P = np.empty((start[-1], 3))
    R = np.empty(start[-1])
    rank = np.arange(n) - np.repeat(np.flatnonzero(new_curve), np.bincount(cid, minlength=C))
    slot = start[cid] + 1 + rank
    P[slot], R[slot] = mean, cross * radius_scale
    f, l = np.flatnonzero(is_first), np.flatnonzero(is_last)
    P[start[:-1]] = mean[f] - half[f, None] * a[f]
    R[start[:-1]] = cross[f] * radius_scale
    P[start[1:] - 1] = mean[l] + half[l, None] * a[l]
    R[start[1:] - 1] = cross[l] * radius_scale
    return Curves(P, R, start)


def write(path: str, curves: Curves, kind: str = "bspline") -> dict:
    """Write the Mitsuba curve text file atomically (temp + rename); returns counts."""
    P, R, start = curves.control_points(kind)
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(R))):
        raise ValueError("curves: non-finite control points")
    row = "%.7g %.7g %.7g %.6g\n"
    fmt = np.full(len(P), row, object)
    fmt[start[1:-1] - 1] = row + "\n"                    # blank line after each curve but the last
    vals = np.concatenate([P, R[:, None]], axis=1).ravel()
    from . import files
    with files.atomic_path(path) as tmp, open(tmp, "w") as f:
        step = 1 << 16                                  # rows per chunk (bounded memory)
        for i in range(0, len(P), step):
            f.write("".join(fmt[i:i + step]) % tuple(vals[4 * i:4 * (i + step)]))
    return {"curves": len(curves), "control_points": len(P),
            "segments": int(len(P) - (3 if kind == "bspline" else 1) * len(curves)),
            "bytes": os.path.getsize(path), "kind": kind}


def read(path: str):
    """(points (P, 3), radius (P,), start (C + 1,)) of a curve file (blank lines split)."""
    pts, starts = [], [0]
    with open(path) as f:
        for line in f:
            s = line.split()
            if not s:
                if len(pts) > starts[-1]:
                    starts.append(len(pts))
                continue
            pts.append([float(x) for x in s])
    if len(pts) > starts[-1]:
        starts.append(len(pts))
    A = np.asarray(pts, np.float64).reshape(-1, 4)
    return A[:, :3], A[:, 3], np.asarray(starts)
