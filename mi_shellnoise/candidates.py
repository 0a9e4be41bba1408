"""Candidate lists on a uniform grid: for each cell, the Gaussians whose truncated support can
reach it. Built once here, in numpy, and consumed by both renderers: the Dr.Jit candidate grid
(``mi_shellnoise/mitsuba/grid.py``, stored in bricks, walked by a 3D-DDA) and the realtime
ray march (``realtime/raymarch.py``, dense lists). Each renderer chooses its own cell size and
padding; the lists follow from the boxes, the origin and the cell alone.

The bound is each Gaussian's support box: the exact axis-aligned box of its truncated
ellipsoid {x : |x - mu|_Sigma <= r_c} (docs/MODEL.md s2), half-extent
r_c sqrt(Sigma_kk) = r_c sqrt(sum_j M_kj^2 s_j^2) per axis (a flat Gaussian, s_3 = 0, has a
flat box). A Gaussian is listed in every cell its box overlaps, faces included: a superset of
the cells its ellipsoid touches (conservative; the box touches a cell the ellipsoid may miss
near the box's corners), never missing one. A renderer evaluates each listed Gaussian in
closed form, so the lists decide only which Gaussians are evaluated, never what they give.

Cells are numbered ``x + res_x (y + res_y z)``; a cell's list holds its Gaussians in
ascending index order.
"""
from __future__ import annotations

import numpy as np


def support_half(frame, scale, truncation: float) -> np.ndarray:
    """(N, 3) float64 half-sides of the exact axis-aligned boxes of the truncated supports of
    Gaussians mean + frame diag(scale) u, |u| <= truncation (``frame`` (N, 3, 3) by columns;
    any frame, not only rotations): truncation sqrt(Sigma_kk)."""
    frame = np.asarray(frame, np.float64).reshape(-1, 3, 3)
    scale = np.asarray(scale, np.float64).reshape(-1, 3)
    return truncation * np.sqrt(np.einsum("nij,nj->ni", frame ** 2, scale ** 2))


def support_boxes(mean, frame, scale, truncation: float):
    """(lo, hi) (N, 3) float64: those boxes around ``mean`` (N, 3)."""
    half = support_half(frame, scale, truncation)
    mean = np.asarray(mean, np.float64).reshape(-1, 3)
    return mean - half, mean + half


def lattice(lo, hi, cell: float):
    """(origin (3,), res (3,) int64) of the grid of cubes of side ``cell`` that covers the
    boxes: origin at their lowest corner, at least one cell per axis."""
    origin = np.min(lo, axis=0)
    res = np.maximum(np.ceil((np.max(hi, axis=0) - origin) / cell).astype(np.int64), 1)
    return origin, res


def cell_ranges(lo, hi, origin, cell: float, res):
    """(c0, c1) (N, 3) int64: the first and last cell each box overlaps on each axis, clipped to
    the grid."""
    res = np.asarray(res, np.int64)
    c0 = np.clip(np.floor((lo - origin) / cell).astype(np.int64), 0, res - 1)
    c1 = np.clip(np.floor((hi - origin) / cell).astype(np.int64), 0, res - 1)
    return c0, c1


def entries(c0, c1) -> np.ndarray:
    """(N,) int64: how many cells each box's range holds (its entries in the lists)."""
    return np.prod(c1 - c0 + 1, axis=1) if len(c0) else np.zeros(0, np.int64)


def pairs(c0, c1):
    """Every (Gaussian, cell) entry of the lists: (g (E,) int64, ijk (E, 3) int64), Gaussian
    by Gaussian, x fastest within its range."""
    n = entries(c0, c1)
    g = np.repeat(np.arange(len(n)), n)
    k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)     # rank within its range
    span = (c1 - c0 + 1)[g]
    ijk = c0[g] + np.stack([k % span[:, 0], (k // span[:, 0]) % span[:, 1],
                            k // (span[:, 0] * span[:, 1])], -1)
    return g, ijk.reshape(-1, 3)


PROJECTED_STEPS = 5


def outside_support(mean, frame, scale, truncation: float, g, ijk, origin, cell: float,
                    pad: float = 0.0, chunk: int = 1 << 20) -> np.ndarray:
    """(E,) bool: the (Gaussian g, cell ijk) pairs whose cell, grown by ``pad`` on every side,
    lies entirely outside Gaussian g's truncated support (a box corner the ellipsoid misses):
    such a pair can be dropped from the lists exactly. A separating plane proves it: with
    M = S^-1 F^-1 (the support is |z| <= r_c, z = M (x - mean)), c and h the cell's centre and
    half-side and z_c = M (c - mean), the plane normal to n = M^T z_c (the support's normal
    where its level set passes through c) has the support on one side up to n.mean + r_c |z_c|
    and the cell from n.c - h |n|_1 = n.mean + |z_c|^2 - h |n|_1 on: disjoint when
    |z_c| - h |n|_1 / |z_c| > r_c; likewise the normal at the cell's point nearest the mean.
    Sheets (s_3 = 0: their support is flat) are never dropped. A third normal comes from
    ``PROJECTED_STEPS`` steps of projected gradient descent of |M (x - mean)|^2 over the cell:
    on the fur bunny's strands the three drop 23.0 % of the box's cells (the first two 19.1 %;
    the exact closest point, 300 steps, 23.4 %)."""
    scale = np.asarray(scale, np.float64).reshape(-1, 3)
    vol = scale[:, 2] > 0
    out = np.zeros(len(g), bool)
    pv = np.nonzero(vol[g])[0]                      # sheets are never dropped: not tested
    if len(pv) == 0:
        return out
    nv = np.nonzero(vol)[0]
    M = np.zeros((len(scale), 3, 3))
    M[nv] = np.linalg.inv(np.asarray(frame, np.float64).reshape(-1, 3, 3)[nv]) \
        / scale[nv][:, :, None]
    # per Gaussian, not per pair: the metric A = M^T M and the projected-gradient step
    # 1 / lambda_max(A)
    A_all = np.zeros_like(M)
    A_all[nv] = np.einsum("nki,nkj->nij", M[nv], M[nv])
    step_all = np.zeros(len(M))
    step_all[nv] = 1.0 / np.maximum(np.linalg.eigvalsh(A_all[nv])[:, -1], 1e-300)
    h = 0.5 * cell + pad
    mean = np.asarray(mean, np.float64)
    for a in range(0, len(pv), chunk):
        rows = pv[a:a + chunk]
        gi = g[rows]
        c = np.asarray(origin, np.float64) + (ijk[rows] + 0.5) * cell
        out[rows] = _separated(M[gi], A_all[gi], step_all[gi], mean[gi], c, h, truncation)
    return out


def _separated(Mg, A, step, mu, c, h, truncation):
    """(E,) bool: cubes of centre c and half-side h lie outside the supports |M (x - mu)| <=
    truncation, proven by one of three separating planes (``outside_support``): the normals
    M^T z_p at the cube's centre, at its point nearest the mean, and at its point a few
    projected-gradient steps on nearer the mean in the support's own metric (where the
    separating plane, if any, is tangent); the plane test for normal M^T z_p is
    z_p . z_c - h |M^T z_p|_1 > r_c |z_p|, valid for any z_p."""
    z = np.einsum("eij,ej->ei", Mg, c - mu)
    p = np.clip(mu, c - h, c + h)
    zs = [z, np.einsum("eij,ej->ei", Mg, p - mu)]
    for _ in range(PROJECTED_STEPS):
        p = np.clip(p - step[:, None] * np.einsum("eij,ej->ei", A, p - mu), c - h, c + h)
    zs.append(np.einsum("eij,ej->ei", Mg, p - mu))
    sep = np.zeros(len(c), bool)
    for zp in zs:
        zn = np.linalg.norm(zp, axis=1)
        n1 = np.abs(np.einsum("eji,ej->ei", Mg, zp)).sum(axis=1)      # |M^T z_p|_1
        sep |= (zn > 0) & (np.einsum("ei,ei->e", zp, z) - h * n1
                           > truncation * (1 + 1e-6) * zn)
    return sep


def linear(ijk, res) -> np.ndarray:
    """Linear cell index x + res_x (y + res_y z)."""
    return ijk[..., 0] + res[0] * (ijk[..., 1] + res[1] * ijk[..., 2])


def dense_lists(g, ijk, res):
    """CSR lists over every cell: (start (cells + 1,) uint32, items (E,) uint32); cell c lists
    items[start[c]:start[c + 1]]."""
    cells = int(np.prod(res))
    cid = linear(ijk, res)
    order = np.argsort(cid, kind="stable")
    start = np.zeros(cells + 1, np.uint32)
    np.cumsum(np.bincount(cid, minlength=cells), out=start[1:])
    return start, g[order].astype(np.uint32)


def brick_lists(g, ijk, res, brick: int):
    """Sparse CSR lists in bricks of ``brick``^3 cells (only bricks with entries are stored):
    (brick_slot (bricks,) uint32: the brick's rank among the occupied ones or ``empty``,
    offsets (occupied brick^3 + 1,) uint32, items (E,) uint32, counts (occupied brick^3,)
    int64). Cell ijk of occupied brick slot s lists items[offsets[i]:offsets[i + 1]],
    i = s brick^3 + linear(ijk mod brick)."""
    rb = (np.asarray(res, np.int64) + brick - 1) // brick
    blin = linear(ijk // brick, rb)
    occupied, slot = np.unique(blin, return_inverse=True)
    loc = ijk % brick
    gidx = slot.reshape(-1) * brick ** 3 + loc[:, 0] + brick * (loc[:, 1] + brick * loc[:, 2])
    order = np.argsort(gidx, kind="stable")
    counts = np.bincount(gidx, minlength=len(occupied) * brick ** 3)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.uint32)
    brick_slot = np.full(int(np.prod(rb)), EMPTY, np.uint32)
    brick_slot[occupied] = np.arange(len(occupied), dtype=np.uint32)
    return brick_slot, offsets, g[order].astype(np.uint32), counts


EMPTY = 0xFFFFFFFF          # brick_slot of a brick without entries
