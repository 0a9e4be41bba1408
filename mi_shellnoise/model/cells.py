"""Sparse shell cells over a triangle mesh (paper Sec. 3.1, docs/MODEL.md s6).

Cell (i, j, k) is the cube [i h, (i+1) h) x [j h, (j+1) h) x [k h, (k+1) h). The shell's cells
are all cells whose centre lies within ``reach = max(|h_min|, |h_max|) + sqrt(3)/2 h`` of the
surface: every point of the surface moved by a height in [h_min, h_max] along its normal lies
in such a cell (its distance to its cell's centre is at most sqrt(3)/2 h), so the impulse test
"the candidate lies in its own cell" loses no part of the shell. Each cell stores its closest
surface point P (relative to the cell corner, so that float32 ports stay exact far from the
origin), the interpolated unit vertex normal N there, and the triangle and barycentrics of P
(for per-vertex fields). No surface parameterization is used.

Construction is exact and vectorized: triangles are split (for enumeration only) until their
edges are at most ``SPLIT`` h, each piece enumerates the cells of its bounding box grown by
``reach``, and the closest point of each (piece, cell) pair is computed exactly (Ericson,
Real-Time Collision Detection 5.1.5); each cell keeps its nearest pair. The true nearest
triangle of a cell centre within ``reach`` always has the centre in its grown box, so the
result equals a brute-force closest-point query.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

SPLIT = 2.0
MAX_CELLS = 1 << 23
PAIR_CHUNK = 1 << 21


@dataclass
class Cells:
    h: float
    ijk: np.ndarray        # (C, 3) int64, sorted lexicographically
    P_local: np.ndarray    # (C, 3) closest surface point - ijk h
    N: np.ndarray          # (C, 3) unit normal at P
    face: np.ndarray       # (C,)  triangle of P (index into the cleaned mesh)
    bary: np.ndarray       # (C, 3) barycentrics of P in that triangle
    distance: np.ndarray   # (C,)  |centre - P|
    cut: np.ndarray = None  # (C, 4) open-boundary cut: keep p0 with p0 . cut[:3] <= cut[3]

    def __len__(self):
        return len(self.ijk)

    @property
    def P(self) -> np.ndarray:
        """Closest surface points in world coordinates (float64)."""
        return self.ijk * self.h + self.P_local

    def centres(self) -> np.ndarray:
        return (self.ijk + 0.5) * self.h


def closest_point_triangle(p, a, b, c):
    """Closest points on triangles (a, b, c) to points p, and their barycentrics; all (K, 3)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    bp = p - b
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    cp = p - c
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    K = len(p)
    bary = np.zeros((K, 3))
    done = np.zeros(K, bool)

    def setb(mask, w0, w1, w2):
        m = mask & ~done
        bary[m, 0], bary[m, 1], bary[m, 2] = w0[m], w1[m], w2[m]
        done[m] = True

    z, o = np.zeros(K), np.ones(K)
    with np.errstate(divide="ignore", invalid="ignore"):
        setb((d1 <= 0) & (d2 <= 0), o, z, z)                                   # vertex a
        setb((d3 >= 0) & (d4 <= d3), z, o, z)                                  # vertex b
        v = d1 / (d1 - d3)
        setb((vc <= 0) & (d1 >= 0) & (d3 <= 0), 1 - v, v, z)                   # edge ab
        setb((d6 >= 0) & (d5 <= d6), z, z, o)                                  # vertex c
        w = d2 / (d2 - d6)
        setb((vb <= 0) & (d2 >= 0) & (d6 <= 0), 1 - w, z, w)                   # edge ac
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        setb((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), z, 1 - w, w)         # edge bc
        den = va + vb + vc
        v, w = vb / den, vc / den
        setb(np.ones(K, bool), 1 - v - w, v, w)                                # interior
    q = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    return q, bary


def _dot(u, v):
    return np.einsum("ij,ij->i", u, v)


def shell_cells(mesh: trimesh.Trimesh, h: float, height=(0.0, 0.0)) -> Cells:
    """The sparse cells of a shell of cell size ``h`` and height range ``height`` over ``mesh``."""
    if not (np.isfinite(h) and h > 0):
        raise ValueError(f"cell size must be a positive number, got {h}")
    reach = max(abs(height[0]), abs(height[1])) + 0.5 * np.sqrt(3.0) * h
    V = np.asarray(mesh.vertices, np.float64)
    F = np.asarray(mesh.faces, np.int64)
    vn = np.asarray(mesh.vertex_normals, np.float64)
    # pieces for enumeration: (face, barycentric corners of the piece)
    pv, pf, pidx = _split(V, F, SPLIT * h)
    pn = np.cross(pv[:, 1] - pv[:, 0], pv[:, 2] - pv[:, 0])      # the pieces' planes
    pn /= np.linalg.norm(pn, axis=1, keepdims=True)
    pd = _dot(pn, pv[:, 0])
    lo = np.floor((pv.min(1) - reach) / h).astype(np.int64)
    hi = np.floor((pv.max(1) + reach) / h).astype(np.int64)
    ext = hi - lo + 1
    n_cells = np.prod(ext, 1)
    if n_cells.sum() > 64 * MAX_CELLS:
        raise ValueError(f"cell size {h} is too small for this mesh (over {MAX_CELLS} cells)")
    best_d = {}
    keys_all, d_all, q_all, b_all, f_all = [], [], [], [], []
    order = np.argsort(n_cells)
    start = 0
    cum = np.cumsum(n_cells[order])
    while start < len(order):
        stop = int(np.searchsorted(cum, (cum[start - 1] if start else 0) + PAIR_CHUNK, "right"))
        stop = max(stop, start + 1)
        sel = order[start:stop]
        start = stop
        cnt = n_cells[sel]
        piece = np.repeat(sel, cnt)
        local = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        e = ext[piece]
        off = np.stack([local % e[:, 0], (local // e[:, 0]) % e[:, 1], local // (e[:, 0] * e[:, 1])], 1)
        ijk = lo[piece] + off
        c = (ijk + 0.5) * h
        # cheap reject by the piece's plane before the exact closest point
        near = np.abs(_dot(c, pn[piece]) - pd[piece]) <= reach
        piece, ijk, c = piece[near], ijk[near], c[near]
        a, b, cc = pv[piece, 0], pv[piece, 1], pv[piece, 2]
        q, bary = closest_point_triangle(c, a, b, cc)
        d = np.linalg.norm(c - q, axis=1)
        ok = d <= reach
        keys_all.append(ijk[ok]); d_all.append(d[ok]); q_all.append(q[ok])
        f_all.append(piece[ok]); b_all.append(bary[ok])
    ijk = np.concatenate(keys_all) if keys_all else np.zeros((0, 3), np.int64)
    if len(ijk) == 0:
        raise ValueError("the shell has no cells (is the mesh empty?)")
    d = np.concatenate(d_all)
    q = np.concatenate(q_all)
    piece = np.concatenate(f_all)
    bary_piece = np.concatenate(b_all)
    # nearest pair per cell: sort by (cell, distance), keep the first of each cell
    order = np.lexsort((d, ijk[:, 2], ijk[:, 1], ijk[:, 0]))
    ijk, d, q, piece, bary_piece = ijk[order], d[order], q[order], piece[order], bary_piece[order]
    first = np.ones(len(ijk), bool)
    first[1:] = np.any(ijk[1:] != ijk[:-1], axis=1)
    ijk, d, q, piece, bary_piece = ijk[first], d[first], q[first], piece[first], bary_piece[first]
    if len(ijk) > MAX_CELLS:
        raise ValueError(f"{len(ijk)} shell cells: more than the cap of {MAX_CELLS}; "
                         "raise shell.cell_size")
    face = pf[piece]
    bary = np.einsum("kj,kjl->kl", bary_piece, pidx[piece])   # piece barycentrics -> face's
    nrm = np.einsum("kl,kli->ki", bary, vn[F[face]])
    ln = np.linalg.norm(nrm, axis=1, keepdims=True)
    fn = np.asarray(mesh.face_normals, np.float64)[face]
    nrm = np.where(ln > 1e-12, nrm / np.maximum(ln, 1e-300), fn)
    # (q / h - ijk) is exact (Sterbenz) and monotone rounding keeps a point on a cell face in
    # exactly one of the two cells: P_local(k - 1) = h (rejected), P_local(k) = 0 (kept)
    out = Cells(float(h), ijk, (q / h - ijk) * h, nrm, face, bary, d)
    out.cut = boundary_cut(mesh, out, reach)
    return out


def boundary_cut(mesh, cl: Cells, reach: float) -> np.ndarray:
    """Per-cell half-plane that stops the tangent plane at an open mesh's boundary.

    For a cell whose centre is within ``reach`` of a boundary edge, the nearest boundary point Q
    and the edge's outward direction e (in the triangle's plane, perpendicular to the edge,
    projected on the cell's tangent plane) give the cut: a candidate's surface position p0
    (cell-local, before the height offset) is kept iff p0 . e <= Q_local . e. Other cells (all
    of a closed mesh) get (0, 0, 0, 0), which keeps everything. Where two boundary edges meet
    (a corner) only the nearest edge cuts: the shell may still overhang by less than h there.
    """
    C = len(cl.ijk)
    cut = np.zeros((C, 4))
    F = np.asarray(mesh.faces, np.int64)
    edges = np.sort(np.stack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], 1).reshape(-1, 2), 1)
    _, inv, cnt = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    bnd = np.nonzero(cnt[inv.reshape(-1)] == 1)[0]           # (face * 3 + corner) of each
    if len(bnd) == 0 or C == 0:
        return cut
    V = np.asarray(mesh.vertices, np.float64)
    f, k = bnd // 3, bnd % 3
    a, b = V[F[f, k]], V[F[f, (k + 1) % 3]]
    other = V[F[f, (k + 2) % 3]]
    e = np.cross(b - a, np.asarray(mesh.face_normals, np.float64)[f])
    e *= np.where(_dot(e, other - a) > 0, -1.0, 1.0)[:, None]  # away from the triangle
    e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-300)
    # candidate (cell, edge) pairs: edge midpoints within reach + half the edge of the centre
    from scipy.spatial import cKDTree
    centres = cl.centres()
    mid, half = 0.5 * (a + b), 0.5 * np.linalg.norm(b - a, axis=1)
    near = cKDTree(centres).query_ball_point(mid, reach + half)
    best = np.full(C, np.inf)
    for ei, cells_i in enumerate(near):
        if not cells_i:
            continue
        ci = np.asarray(cells_i)
        ab = b[ei] - a[ei]
        t = np.clip(((centres[ci] - a[ei]) @ ab) / max(ab @ ab, 1e-300), 0.0, 1.0)
        Q = a[ei] + t[:, None] * ab
        dist = np.linalg.norm(centres[ci] - Q, axis=1)
        upd = (dist <= reach) & (dist < best[ci])
        ci, Q = ci[upd], Q[upd]
        best[ci] = dist[upd]
        N = cl.N[ci]
        en = e[ei] - _dot(np.broadcast_to(e[ei], N.shape), N)[:, None] * N
        en /= np.maximum(np.linalg.norm(en, axis=1, keepdims=True), 1e-300)
        Ql = (Q / cl.h - cl.ijk[ci]) * cl.h
        cut[ci, :3] = en
        cut[ci, 3] = _dot(Ql, en)
    return cut


def _split(V, F, max_edge):
    """Pieces of triangles with edges <= max_edge: (P, 3, 3) corners, (P,) face, (P, 3, 3)
    barycentric coordinates of each corner in its face (to map barycentrics back)."""
    verts = V[F]                                     # (T, 3, 3)
    bar = np.broadcast_to(np.eye(3), (len(F), 3, 3)).copy()
    face = np.arange(len(F))
    out_v, out_f, out_b = [], [], []
    for _ in range(40):
        e = np.max(np.linalg.norm(verts - np.roll(verts, 1, axis=1), axis=2), axis=1)
        small = e <= max_edge
        out_v.append(verts[small]); out_f.append(face[small]); out_b.append(bar[small])
        verts, bar, face = verts[~small], bar[~small], face[~small]
        if len(face) == 0:
            break
        m = 0.5 * (verts + np.roll(verts, -1, axis=1))       # midpoints ab, bc, ca
        mb = 0.5 * (bar + np.roll(bar, -1, axis=1))
        a, b, c = verts[:, 0], verts[:, 1], verts[:, 2]
        ab, bc, ca = m[:, 0], m[:, 1], m[:, 2]
        Ba, Bb, Bc = bar[:, 0], bar[:, 1], bar[:, 2]
        Bab, Bbc, Bca = mb[:, 0], mb[:, 1], mb[:, 2]
        verts = np.concatenate([np.stack(t, 1) for t in
                                ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
        bar = np.concatenate([np.stack(t, 1) for t in
                              ((Ba, Bab, Bca), (Bab, Bb, Bbc), (Bca, Bbc, Bc), (Bab, Bbc, Bca))])
        face = np.tile(face, 4)
    return np.concatenate(out_v), np.concatenate(out_f), np.concatenate(out_b)


def tangent_frame(N, direction=None):
    """Unit tangents T at normals N: ``direction`` (world vectors, (C, 3)) projected onto the
    tangent plane where it is not parallel to N, else the branchless ONB of Duff et al. 2017."""
    N = np.asarray(N, np.float64)
    s = np.where(N[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (s + N[:, 2])
    b = N[:, 0] * N[:, 1] * a
    T = np.stack([1 + s * N[:, 0] ** 2 * a, s * b, -s * N[:, 0]], 1)
    if direction is not None:
        dvec = np.broadcast_to(np.asarray(direction, np.float64), N.shape)
        t = dvec - np.sum(dvec * N, 1, keepdims=True) * N
        ln = np.linalg.norm(t, axis=1, keepdims=True)
        ok = ln[:, 0] > 1e-6 * np.maximum(np.linalg.norm(dvec, axis=1), 1e-300)
        T = np.where(ok[:, None], t / np.maximum(ln, 1e-300), T)
    return T / np.linalg.norm(T, axis=1, keepdims=True)
