"""Sparse shell cells over a triangle mesh (paper Sec. 3.1, docs/MODEL.md section 6).

Cell (i, j, k) is the cube [i h, (i+1) h) x [j h, (j+1) h) x [k h, (k+1) h). The shell's cells
are all cells whose centre lies within ``reach = max(|h_min|, |h_max|) + sqrt(3)/2 h`` of the
surface: every point of the surface moved by a height in [h_min, h_max] along its normal lies
in such a cell (its distance to its cell's centre is at most sqrt(3)/2 h), so the impulse test
"the candidate lies in its own cell" loses no part of the shell. No surface parameterization
is used.

**One record per layer.** The surface within ``reach`` of a cell's centre (the triangles of
the mesh clipped to that ball) falls into connected pieces: two triangles are in one piece
when they share an edge that comes within ``reach`` of the centre (plus ``LINK_TOL`` h, so that
rounding never splits a surface that touches the ball's boundary). Each piece is a *layer* of
the cell and gets one record: its nearest point P to the centre (relative to the cell corner,
so that float32 ports stay exact far from the origin), the interpolated unit vertex normal N
there, the triangle and barycentrics of P (for per-vertex fields), its distance, the
open-boundary cut of that layer, and ``slot`` (0 for the nearest layer, 1 for the next...).
A single surface gives one layer (the paper's closest point); layered surfaces (fur cards over
a body, both sides of a thin ear, a crease) give one per layer, so each gets its own impulses.
Where two layers join within reach (the rim of a thin shape, a tube thinner than reach) they
are one piece and the cell holds its nearest point only. At most ``MAX_LAYERS`` per cell (the
nearest; the others are counted in ``Cells.dropped``).

Construction is exact and vectorized: triangles are split (for enumeration only) until their
edges are at most ``split_length`` (2 h, or 4 reach for a tall shell), each piece enumerates
the cells of its bounding box grown by ``reach``, and the closest point of each (piece, cell)
pair is computed exactly (Ericson, Real-Time Collision Detection 5.1.5). The true nearest
triangle of a cell centre within ``reach`` always has the centre in its grown box, whatever
the split, so the records equal brute-force closest-point queries. Memory: pairs are processed in chunks of whole bricks of
``BRICK``^3 cells (a cell's pairs are all in one chunk) of at most about ``PAIR_CHUNK`` pairs,
so the working set is bounded and the peak is the records plus one chunk.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np
import trimesh

SPLIT = 2.0
SPLIT_REACH = 4.0          # a piece's edges: at most max(SPLIT h, SPLIT_REACH reach)
MAX_CELLS = 1 << 23        # records of one shell
MAX_LAYERS = 4             # records (layers) per cell, the nearest
PAIR_CHUNK = 1 << 19       # (piece, cell) pairs per chunk: the working set
BRICK = 16                 # cells per side of the bricks chunks are made of
LINK_TOL = 1e-6            # x h: triangles this far past reach still join pieces (rounding)


@dataclass
class Cells:
    h: float
    ijk: np.ndarray        # (C, 3) int64, sorted lexicographically, then by slot
    P_local: np.ndarray    # (C, 3) closest surface point of the layer - ijk h
    N: np.ndarray          # (C, 3) unit normal at P
    face: np.ndarray       # (C,)  triangle of P (index into the cleaned mesh)
    bary: np.ndarray       # (C, 3) barycentrics of P in that triangle
    distance: np.ndarray   # (C,)  |centre - P|
    cut: np.ndarray = None  # (C, 4) open-boundary cut: keep p0 with p0 . cut[:3] <= cut[3]
    slot: np.ndarray = None  # (C,) layer of the cell: 0 nearest, 1 next, ... (seeds its hash)
    dropped: int = 0        # layers beyond MAX_LAYERS (not stored)

    def __post_init__(self):
        if self.slot is None:
            self.slot = np.zeros(len(self.ijk), np.int64)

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


def shell_cells(mesh: trimesh.Trimesh, h: float, height=(0.0, 0.0), progress=None) -> Cells:
    """The sparse cells of a shell of cell size ``h`` and height range ``height`` over ``mesh``:
    one record per (cell, layer), see the module docstring. ``progress``: a function
    ``(description, total) -> context manager of update(n)`` (``mi_shellnoise.progress.bar``)
    told of the (piece, cell) pairs done."""
    sm = ShellMesh(mesh, h, height, index=False)
    # pieces, for enumeration only (closest points are taken on whole triangles)
    pv, pf = _split(sm.V, sm.F, split_length(h, sm.reach))
    lo, hi = _box(pv, h, sm.reach + LINK_TOL * h)
    if np.prod(hi - lo + 1, 1).sum() > 64 * MAX_CELLS:
        raise ValueError(f"cell size {h} is too small for this mesh (over {MAX_CELLS} cells)")
    if max(np.abs(lo).max(), np.abs(hi).max()) >= 2 ** 31 - BRICK:
        raise ValueError(f"cell coordinates beyond 32 bits (the mesh reaches "
                         f"{np.abs(sm.V).max():.3g} from the origin with cells of {h:g})")
    # (piece, brick) rows, sorted by brick: a chunk is a run of whole bricks
    blo, bhi = lo // BRICK, hi // BRICK
    bext = bhi - blo + 1
    nb = np.prod(bext, 1)
    piece = np.repeat(np.arange(len(pv), dtype=np.int32), nb)      # compact: 16 B a row
    local = np.arange(nb.sum())
    local -= np.repeat(np.cumsum(nb) - nb, nb)
    brick = np.empty((len(piece), 3), np.int32)
    for ax in range(3):
        e = bext[piece, ax]
        brick[:, ax] = blo[piece, ax] + local % e
        local //= e
    del local, e, blo, bhi, bext, nb
    order = np.lexsort((brick[:, 2], brick[:, 1], brick[:, 0]))
    piece, brick = piece[order], brick[order]
    del order
    cnt = np.prod(np.minimum(hi[piece], brick * BRICK + BRICK - 1)
                  - np.maximum(lo[piece], brick * BRICK) + 1, 1)
    del lo, hi
    new = np.ones(len(brick), bool)
    new[1:] = np.any(brick[1:] != brick[:-1], axis=1)
    bstart = np.append(np.nonzero(new)[0], len(brick))       # rows of each brick
    del new
    cum = np.cumsum(np.add.reduceat(cnt, bstart[:-1])) if len(cnt) else np.zeros(0, np.int64)
    parts, dropped, n_rec = [], 0, 0
    b0 = 0
    with (progress or _quiet)("shell cells", int(cum[-1]) if len(cum) else 0) as update:
        while b0 < len(cum):
            b1 = max(int(np.searchsorted(cum, (cum[b0 - 1] if b0 else 0) + PAIR_CHUNK,
                                         "right")), b0 + 1)
            rows = slice(bstart[b0], bstart[b1])
            update(int(cum[b1 - 1] - (cum[b0 - 1] if b0 else 0)))
            b0 = b1
            b = brick[rows].astype(np.int64) * BRICK
            part, drop = sm.records(piece[rows], b, b + BRICK - 1, cnt[rows], pv, pf)
            dropped += drop
            n_rec += len(part[0])
            if n_rec > MAX_CELLS:
                raise ValueError(f"over {MAX_CELLS} shell cells (the cap); raise "
                                 "shell.cell_size")
            parts.append(part)
    if n_rec == 0:
        raise ValueError("the shell has no cells (is the mesh empty?)")
    return _cells_of(parts, h, dropped)


def _cells_of(parts, h, dropped) -> Cells:
    """``Cells`` of the record chunks of ``ShellMesh.records``, in lexicographic
    (i, j, k, slot) order (one array at a time)."""
    ijk = np.concatenate([p[0] for p in parts]) if parts else np.zeros((0, 3), np.int64)
    slot = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0, np.int64)
    order = np.lexsort((slot, ijk[:, 2], ijk[:, 1], ijk[:, 0]))
    ijk, slot = ijk[order], slot[order]
    empty = [np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros((0, 3)),
             np.zeros(0), np.zeros((0, 4))]
    cols = []
    for k in range(2, 8):
        a = np.concatenate([p[k] for p in parts])[order] if parts else empty[k - 2]
        for p in parts:
            p[k] = None
        cols.append(a)
    P_local, N, face, bary, d, cut = cols
    return Cells(float(h), ijk, P_local, N, face, bary, d, cut, slot, dropped)


class ShellMesh:
    """A mesh prepared for the shell cells of any box of cells (render-time generation
    builds the cells of a region, not of the whole shell): its edge topology, its triangles'
    planes and, with ``index``, its triangles listed per brick of ``BRICK``^3 cells that their
    boxes grown by reach touch. ``cells_in(lo, hi)`` gives the records ``shell_cells`` gives for
    the cells of the box, bit for bit (a cell's records depend only on the triangles within
    reach of its centre, and every such triangle is near the box)."""

    def __init__(self, mesh, h: float, height=(0.0, 0.0), index: bool = True):
        if not (np.isfinite(h) and h > 0):
            raise ValueError(f"cell size must be a positive number, got {h}")
        self.h = float(h)
        self.reach = max(abs(height[0]), abs(height[1])) + 0.5 * np.sqrt(3.0) * h
        self.V = np.asarray(mesh.vertices, np.float64)
        self.F = np.asarray(mesh.faces, np.int64)
        self.vn = np.asarray(mesh.vertex_normals, np.float64)
        self.fn = np.asarray(mesh.face_normals, np.float64)
        self.topo = _edges(self.F)
        tri = self.V[self.F]
        fp = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])   # the triangles' planes
        self.fp = fp / np.linalg.norm(fp, axis=1, keepdims=True)
        self.fd = _dot(self.fp, tri[:, 0])
        if index:
            lo, hi = _box(tri, h, self.reach + LINK_TOL * h)
            self._index(lo // BRICK, hi // BRICK)

    def _index(self, blo, bhi):
        """CSR of the triangles by brick: ``self.keys`` (sorted brick keys), ``self.start``,
        ``self.tris``."""
        ext = bhi - blo + 1
        n = np.prod(ext, 1)
        tri = np.repeat(np.arange(len(n)), n)
        k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        e = ext[tri]
        b = blo[tri] + np.stack([k % e[:, 0], (k // e[:, 0]) % e[:, 1],
                                 k // (e[:, 0] * e[:, 1])], 1)
        key = _brick_key(b)
        order = np.argsort(key, kind="stable")
        key, self.tris = key[order], tri[order]
        self.keys, first = np.unique(key, return_index=True)
        self.start = np.append(first, len(key))

    def triangles_near(self, lo, hi) -> np.ndarray:
        """Triangles whose boxes grown by reach touch the bricks of cells [lo, hi] (inclusive,
        int64 (3,)): every triangle within reach of a cell of the box, and a few more."""
        blo, bhi = np.asarray(lo) // BRICK, np.asarray(hi) // BRICK
        g = np.stack(np.meshgrid(*[np.arange(a, b + 1) for a, b in zip(blo, bhi)],
                                 indexing="ij"), -1).reshape(-1, 3)
        key = _brick_key(g)
        pos = np.searchsorted(self.keys, key)
        pos = np.minimum(pos, max(len(self.keys) - 1, 0))
        hit = pos[(len(self.keys) > 0) & (self.keys[pos] == key)] if len(self.keys) else pos[:0]
        if len(hit) == 0:
            return np.zeros(0, np.int64)
        return np.unique(np.concatenate([self.tris[self.start[i]:self.start[i + 1]]
                                         for i in hit]))

    def cells_in(self, lo, hi) -> Cells:
        """The shell's records of the cells in [lo, hi] (inclusive integer cell ranges)."""
        return self.cells_in_boxes(np.asarray(lo, np.int64)[None], np.asarray(hi, np.int64)[None])

    def cells_in_boxes(self, lo, hi) -> Cells:
        """The shell's records of the cells of boxes [lo[b], hi[b]] (B, 3), each (cell,
        layer) once, lexicographic: the triangles near any box split once, the records made
        box by box in groups of at most about ``PAIR_CHUNK`` (piece, cell) pairs (a cell is
        then complete in each group that holds it, and kept once)."""
        lo, hi = np.asarray(lo, np.int64).reshape(-1, 3), np.asarray(hi, np.int64).reshape(-1, 3)
        near = [self.triangles_near(a, b) for a, b in zip(lo, hi)]
        tris = np.unique(np.concatenate(near)) if near else np.zeros(0, np.int64)
        pv, pf = _split(self.V, self.F[tris], split_length(self.h, self.reach))
        pf = tris[pf] if len(tris) else pf
        plo, phi = _box(pv, self.h, self.reach + LINK_TOL * self.h)
        # (piece, box) rows: the pieces of each box's triangles that reach into the box
        pos = np.searchsorted(tris, np.concatenate(near)) if near else np.zeros(0, np.int64)
        box_of = np.repeat(np.arange(len(lo)), [len(t) for t in near])
        tri_pieces = _csr_of(pf, tris)
        rows_p, rows_b = _expand(tri_pieces, pos, box_of)
        clo, chi = np.maximum(plo[rows_p], lo[rows_b]), np.minimum(phi[rows_p], hi[rows_b])
        cnt = np.prod(np.maximum(chi - clo + 1, 0), 1) if len(rows_p) else \
            np.zeros(0, np.int64)
        keep = cnt > 0
        rows_p, rows_b, cnt = rows_p[keep], rows_b[keep], cnt[keep]
        parts, dropped = [], 0
        per_box = np.bincount(rows_b, weights=cnt, minlength=len(lo))
        for group in _box_groups(per_box, PAIR_CHUNK):
            sel = np.isin(rows_b, group)
            if not np.any(sel):
                continue
            part, drop = self.records(rows_p[sel], lo[rows_b[sel]], hi[rows_b[sel]], cnt[sel],
                                      pv, pf)
            parts.append(part)
            dropped += drop
        return _dedupe(_cells_of(parts, self.h, dropped))

    def records(self, piece, blo, bhi, cnt, pv, pf):
        """Records of the cells of pieces' boxes within boxes [blo, bhi] (one box per row; a
        cell's pieces all in this call): [ijk, slot, P_local, N, face, bary, distance, cut] and
        the number of layers dropped beyond MAX_LAYERS."""
        return _chunk(piece, blo, bhi, cnt, self.h, self.reach, self.V, self.F, self.vn,
                      self.fn, self.topo, pv, pf, self.fp, self.fd)


def _csr_of(pf, tris):
    """(start, pieces): the pieces of each triangle of the sorted ``tris`` (CSR over the
    positions of ``tris``), from each piece's triangle ``pf``."""
    pos = np.searchsorted(tris, pf)
    order = np.argsort(pos, kind="stable")
    start = np.searchsorted(pos[order], np.arange(len(tris) + 1))
    return start, order


def _expand(csr, pos, box_of):
    """(piece, box) rows: every piece of triangle position ``pos[i]``, with ``box_of[i]``."""
    start, pieces = csr
    n = start[pos + 1] - start[pos]
    rows_b = np.repeat(box_of, n)
    k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    return pieces[np.repeat(start[pos], n) + k], rows_b


def _box_groups(weight, limit):
    """Lists of box indices whose weights sum to at most ``limit`` (one box at least)."""
    groups, cur, acc = [], [], 0.0
    for b, w in enumerate(weight):
        if cur and acc + w > limit:
            groups.append(cur)
            cur, acc = [], 0.0
        cur.append(b)
        acc += w
    if cur:
        groups.append(cur)
    return groups


def _dedupe(c: Cells) -> Cells:
    """``c`` with each (cell, layer) once (the rows are sorted: duplicates are adjacent and
    equal, a cell's records being the same in every group that made them)."""
    if len(c) < 2:
        return c
    key = np.concatenate([c.ijk, c.slot[:, None]], 1)
    keep = np.ones(len(c), bool)
    keep[1:] = np.any(key[1:] != key[:-1], axis=1)
    if keep.all():
        return c
    return Cells(c.h, c.ijk[keep], c.P_local[keep], c.N[keep], c.face[keep], c.bary[keep],
                 c.distance[keep], c.cut[keep], c.slot[keep], c.dropped)


def _brick_key(b) -> np.ndarray:
    """One int64 per brick coordinate triple (bricks within +-2^20 on each axis)."""
    b = np.asarray(b, np.int64) + (1 << 20)
    return (b[..., 0] << 42) | (b[..., 1] << 21) | b[..., 2]


@contextlib.contextmanager
def _quiet(desc, total):
    """No progress shown (the default of ``progress`` arguments)."""
    yield lambda n=1: None


def split_length(h: float, reach: float) -> float:
    """The longest edge of a piece: ``SPLIT`` h, or ``SPLIT_REACH`` reach for a tall shell (a
    piece's grown box holds (L + 2 reach)^3 / h^3 cells for L^2 / 2 of surface: least near
    L = 4 reach; the records do not depend on it, only the work of enumerating them)."""
    return max(SPLIT * h, SPLIT_REACH * reach)


def unique_rows(ijk):
    """``np.unique(ijk, axis=0, return_inverse=True)`` of integer rows (the same sorted rows,
    lexicographic, and the same inverse), through one int64 key per row: a row sort on a
    structured view is several times slower than sorting integers."""
    ijk = np.asarray(ijk, np.int64).reshape(-1, 3)
    if len(ijk) == 0:
        return ijk.copy(), np.zeros(0, np.int64)
    lo = ijk.min(0)
    ext = ijk.max(0) - lo + 1
    if float(ext[0]) * float(ext[1]) * float(ext[2]) >= 2.0 ** 62:      # keys would overflow
        rows, inv = np.unique(ijk, axis=0, return_inverse=True)
        return rows, inv.reshape(-1)
    key = ((ijk[:, 0] - lo[0]) * ext[1] + (ijk[:, 1] - lo[1])) * ext[2] + (ijk[:, 2] - lo[2])
    keys, first, inv = np.unique(key, return_index=True, return_inverse=True)
    return ijk[first], inv.reshape(-1)


def _edges(F):
    """Edge topology: edge id of each (face, corner k) edge (corner k to k + 1), the number of
    triangles on each edge, and the triangles of each edge (CSR: ``start``, ``faces``)."""
    he = np.sort(np.stack([F, np.roll(F, -1, axis=1)], -1).reshape(-1, 2), 1)
    _, inv, count = np.unique(he, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    order = np.argsort(inv, kind="stable")
    start = np.concatenate([[0], np.cumsum(count)])
    return {"edge": inv.reshape(-1, 3), "count": count, "start": start,
            "faces": order // 3}


def _segment(c, a, b):
    """Closest points of segments [a, b] to points c and their distances (all (K, 3))."""
    ab = b - a
    t = np.clip(_dot(c - a, ab) / np.maximum(_dot(ab, ab), 1e-300), 0.0, 1.0)
    q = a + t[:, None] * ab
    return q, np.linalg.norm(c - q, axis=1)


def _box(pv, h, reach):
    """Cells of each piece's bounding box grown by reach: (lo, hi) inclusive, int64."""
    return (np.floor((pv.min(1) - reach) / h).astype(np.int64),
            np.floor((pv.max(1) + reach) / h).astype(np.int64))


def _chunk(piece, blo, bhi, cnt, h, reach, V, F, vn, fn, topo, pv, pf, fp, fd):
    """Records of the cells of the pieces' boxes within boxes [blo, bhi] (per row; every
    piece near a cell in the same call): [ijk, slot, P_local, N, face, bary, distance, cut]
    and the number of layers dropped beyond MAX_LAYERS."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    grow = reach + LINK_TOL * h     # triangles just outside reach: connectivity only
    lo, hi = _box(pv[piece], h, grow)
    clo, chi = np.maximum(lo, blo), np.minimum(hi, bhi)
    del lo, hi
    row = np.repeat(np.arange(len(piece)), cnt)
    local = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    e = (chi - clo + 1)[row]
    ijk = clo[row] + np.stack([local % e[:, 0], (local // e[:, 0]) % e[:, 1],
                               local // (e[:, 0] * e[:, 1])], 1)
    pc = piece[row]
    del row, local, e
    c = (ijk + 0.5) * h
    face = pf[pc]
    del pc
    near = np.abs(_dot(c, fp[face]) - fd[face]) <= grow     # cheap reject by the plane
    ijk, face, c = ijk[near], face[near], c[near]
    # the closest point on the whole triangle (the piece only found the pair)
    q, bary = closest_point_triangle(c, V[F[face, 0]], V[F[face, 1]], V[F[face, 2]])
    d = np.linalg.norm(c - q, axis=1)
    ok = d <= grow
    ijk, face, q, bary, d = ijk[ok], face[ok], q[ok], bary[ok], d[ok]
    # nodes: (cell, triangle) with the triangle's nearest point (its nearest piece)
    cells, cid = unique_rows(ijk)
    o = np.lexsort((d, face, cid))
    first = np.ones(len(o), bool)
    first[1:] = (cid[o][1:] != cid[o][:-1]) | (face[o][1:] != face[o][:-1])
    o = o[first]
    cid, face, q, bary, d = cid[o], face[o], q[o], bary[o], d[o]
    n = len(cid)
    cen = (cells[cid] + 0.5) * h
    key = cid * len(F) + face                                # sorted (cid, face)
    # links: triangles on an edge of a node's triangle that comes within reach of the centre
    src, dst = [np.arange(n)], [np.arange(n)]
    bnd = []                                                 # (node, corner) boundary edges
    for k in range(3):
        a, b = V[F[face, k]], V[F[face, (k + 1) % 3]]
        _, de = _segment(cen, a, b)
        edge = topo["edge"][face, k]
        m = de <= grow
        cm = topo["count"][edge]
        bnd.append(np.nonzero((de <= reach) & (cm == 1))[0])
        idx = np.nonzero(m & (cm > 1))[0]
        rep = np.repeat(idx, cm[idx])
        off = np.arange(len(rep)) - np.repeat(np.cumsum(cm[idx]) - cm[idx], cm[idx])
        other = topo["faces"][topo["start"][edge[rep]] + off]
        want = cid[rep] * len(F) + other
        pos = np.minimum(np.searchsorted(key, want), max(n - 1, 0))
        hit = (key[pos] == want) & (other != face[rep])
        src.append(rep[hit])
        dst.append(pos[hit])
    src, dst = np.concatenate(src), np.concatenate(dst)
    g = coo_matrix((np.ones(len(src), np.int8), (src, dst)), shape=(n, n)).tocsr()
    _, label = connected_components(g, directed=False)
    # a layer's record: its nearest node (ties: the lower triangle)
    o = np.lexsort((face, d, label))
    first = np.ones(n, bool)
    first[1:] = label[o][1:] != label[o][:-1]
    rec = o[first]                                           # one node per label
    rec = rec[d[rec] <= reach]       # a piece only within the tolerance is not a layer
    # the layer's cut: its nearest boundary edge within reach
    cut_q = np.zeros((0, 3))
    bi = np.concatenate([np.full(len(b), k) for k, b in enumerate(bnd)]).astype(np.int64)
    bn = np.concatenate(bnd)
    if len(bn):
        fa, kk = face[bn], bi
        a, b = V[F[fa, kk]], V[F[fa, (kk + 1) % 3]]
        Q, dq = _segment(cen[bn], a, b)
        ob = np.lexsort((kk, fa, dq, label[bn]))
        fb = np.ones(len(ob), bool)
        fb[1:] = label[bn][ob][1:] != label[bn][ob][:-1]
        ob = ob[fb]
        cut_label, cut_q = label[bn][ob], Q[ob]
        cut_e = np.cross(b[ob] - a[ob], fn[fa[ob]])
        other = V[F[fa[ob], (kk[ob] + 2) % 3]]
        cut_e *= np.where(_dot(cut_e, other - a[ob]) > 0, -1.0, 1.0)[:, None]  # outward
        cut_e /= np.maximum(np.linalg.norm(cut_e, axis=1, keepdims=True), 1e-300)
    # slots: the layers of a cell by distance
    rc, rd = cid[rec], d[rec]
    o = np.lexsort((face[rec], rd, rc))
    rec = rec[o]
    rc = rc[o]
    start = np.ones(len(rec), bool)
    start[1:] = rc[1:] != rc[:-1]
    first_idx = np.maximum.accumulate(np.where(start, np.arange(len(rec)), 0))
    slot = np.arange(len(rec)) - first_idx
    keep = slot < MAX_LAYERS
    dropped = int(np.sum(~keep))
    rec, slot = rec[keep], slot[keep]
    ijk_r = cells[cid[rec]]
    fr, br = face[rec], bary[rec]
    nrm = np.einsum("kl,kli->ki", br, vn[F[fr]])
    ln = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = np.where(ln > 1e-12, nrm / np.maximum(ln, 1e-300), fn[fr])
    cut = np.zeros((len(rec), 4))
    if len(cut_q):
        pos = np.searchsorted(cut_label, label[rec])
        pos = np.minimum(pos, len(cut_label) - 1)
        has = cut_label[pos] == label[rec]
        en = cut_e[pos[has]]
        Nh = nrm[has]
        en = en - _dot(en, Nh)[:, None] * Nh                  # in the layer's tangent plane
        en /= np.maximum(np.linalg.norm(en, axis=1, keepdims=True), 1e-300)
        Ql = (cut_q[pos[has]] / h - ijk_r[has]) * h
        cut[has, :3] = en
        cut[has, 3] = _dot(Ql, en)
    # (q / h - ijk) is exact (Sterbenz) and monotone rounding keeps a point on a cell face in
    # exactly one of the two cells: P_local(k - 1) = h (rejected), P_local(k) = 0 (kept)
    P_local = (q[rec] / h - ijk_r) * h
    return [ijk_r, slot.astype(np.int64), P_local, nrm, fr, br, d[rec], cut], dropped


def _split(V, F, max_edge):
    """Pieces of triangles with edges <= max_edge: (P, 3, 3) corners and (P,) their triangle
    (the pieces only enumerate cells: a small box per piece)."""
    verts = V[F]                                     # (T, 3, 3)
    face = np.arange(len(F))
    out_v, out_f = [], []
    for _ in range(40):
        e = np.max(np.linalg.norm(verts - np.roll(verts, 1, axis=1), axis=2), axis=1)
        small = e <= max_edge
        out_v.append(verts[small]); out_f.append(face[small])
        verts, face = verts[~small], face[~small]
        if len(face) == 0:
            break
        m = 0.5 * (verts + np.roll(verts, -1, axis=1))       # midpoints ab, bc, ca
        a, b, c = verts[:, 0], verts[:, 1], verts[:, 2]
        ab, bc, ca = m[:, 0], m[:, 1], m[:, 2]
        verts = np.concatenate([np.stack(t, 1) for t in
                                ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
        face = np.tile(face, 4)
    return np.concatenate(out_v), np.concatenate(out_f)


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
