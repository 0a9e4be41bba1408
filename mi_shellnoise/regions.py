"""A noise cut into regions that are generated when a renderer first needs them.

The renderers' candidate grid (``mitsuba/grid.py``) is a lattice of cubic cells of side
``cell`` in bricks of 8^3 cells and regions of ``rb``^3 bricks (``Lattice``, in the renderer's
local coordinates: world minus its float64 centre). A region is the unit of generation and of
residence. What it holds (``build``):

* its records: every Gaussian whose support box (``candidates.support_boxes``), padded by
  the lattice's ``pad``, overlaps the region's box, in Morton order of their means within the
  region, ties by ``uid``. A Gaussian that reaches into several regions is a record of each;
  its ``uid`` (two uint32) is the same in all of them;
* its lists: for every cell of the region, its records whose padded box overlaps the cell and
  whose support does not provably miss it (``candidates.outside_support``), in record order.

A cell's list is a function of the cell alone (the Gaussians that reach it, ordered by their
means), not of which regions are generated with it or when: so an image rendered from regions
generated on demand, into a pool of any size, is the image of the same lattice with every
region resident.

Where the Gaussians come from (a source: ``bounds``, ``occupied``, ``gaussians``):

* ``ExplicitSource``: a ``GaussianSet`` given whole (an .npz, explicit impulses): regions
  select from it;
* ``ProceduralSource``: a shell's definition (mesh, parameters, fields, kernel: docs/MODEL.md
  s6 to s9): a region's Gaussians are generated from the shell cells within one kernel reach
  of it (``cells.ShellMesh``, ``shell.bake_fields``, ``impulses``), so nothing of the shell
  exists but the regions asked for. Their uid is (cell i, j, k mod 2^16, layer, candidate,
  kernel Gaussian): two Gaussians share one only when their cells lie a multiple of 65536
  cells apart on every axis.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import candidates, morton
from .model import cells as cells_mod
from .model import impulses as imp_mod
from .model.gaussian import GaussianSet
from .model.shell import bake_fields, check_cell_size

BRICK = 8                  # cells per brick side (the walks' shift and mask assume 8)
CELLS = BRICK ** 3
PAIR_CHUNK = 1 << 20       # (record, cell) pairs per step of a list build
DEFAULT_CELL_FACTOR = 0.6  # cell side / median support-box side (mitsuba/grid.py measured it)
SAMPLE_CELLS = 256         # shell cells sampled for the median box side of a definition
MORTON_BITS = 21           # per axis of a record's order in its region (ties: by uid)


@dataclass(frozen=True)
class Lattice:
    """Cells of side ``cell`` from ``origin`` (local coordinates), ``regions`` (3,) regions of
    ``rb``^3 bricks of 8^3 cells per axis; ``pad``: how far every support box is grown."""

    origin: tuple
    cell: float
    pad: float
    rb: int
    regions: tuple

    @property
    def side(self) -> float:
        """A region's side."""
        return self.cell * BRICK * self.rb

    @property
    def res(self) -> np.ndarray:
        """Cells per axis."""
        return np.asarray(self.regions, np.int64) * self.rb * BRICK

    @property
    def brick_res(self) -> np.ndarray:
        return np.asarray(self.regions, np.int64) * self.rb

    @property
    def count(self) -> int:
        """Regions in the lattice."""
        return int(np.prod(self.regions))

    def region_ijk(self, r) -> np.ndarray:
        """(R, 3) int64 coordinates of regions ``r`` (x fastest)."""
        r = np.asarray(r, np.int64)
        nx, ny, _ = self.regions
        return np.stack([r % nx, (r // nx) % ny, r // (nx * ny)], -1)

    def region_id(self, ijk) -> np.ndarray:
        ijk = np.asarray(ijk, np.int64)
        nx, ny, _ = self.regions
        return ijk[..., 0] + nx * (ijk[..., 1] + ny * ijk[..., 2])

    def region_box(self, r):
        """(lo, hi) (R, 3) float64 boxes of regions ``r``."""
        lo = np.asarray(self.origin) + self.region_ijk(r) * self.side
        return lo, lo + self.side

    def region_ranges(self, lo, hi):
        """(r0, r1) (N, 3) int64: the first and last region each box overlaps per axis
        (clipped to the lattice)."""
        top = np.asarray(self.regions, np.int64) - 1
        o = np.asarray(self.origin)
        r0 = np.clip(np.floor((lo - o) / self.side).astype(np.int64), 0, top)
        r1 = np.clip(np.floor((hi - o) / self.side).astype(np.int64), 0, top)
        return r0, r1


def make_lattice(lo, hi, cell: float, rb: int = 2, max_bricks: int = 1 << 26) -> Lattice:
    """The lattice of cells of side ``cell`` (enlarged by 1.25 while it would have more than
    ``max_bricks`` bricks) covering the boxes' bounds [lo, hi] (local coordinates), padded as
    ``mitsuba.grid.CandidateGrid`` pads: by more than float32 rounding of a walk, so a sheet
    on a cell face is listed on both sides."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and cell > 0):
        raise ValueError("the noise's bounds are not finite")
    ext = np.maximum(hi - lo, 0.0)
    cell = max(float(cell), float(ext.max()) / 4096, 1e-30)
    while True:
        pad = 1e-4 * cell + 4e-7 * float(max(np.abs(lo).max(), np.abs(hi).max()))
        side = cell * BRICK * rb
        regions = np.maximum(np.ceil((ext + 2 * pad) / side).astype(np.int64), 1)
        if int(np.prod(regions)) * rb ** 3 <= max_bricks:
            break
        cell *= 1.25
    return Lattice(tuple(float(v) for v in lo - pad), cell, pad, int(rb),
                   tuple(int(v) for v in regions))


def choose_lattice(source, cell_factor: float = DEFAULT_CELL_FACTOR,
                   max_bricks: int = 1 << 26) -> Lattice:
    """The lattice of a source: cells of ``cell_factor`` x the median support-box side of
    its ``sample()`` (what ``mitsuba.grid.CandidateGrid`` measured best), regions of ``rb``^3
    bricks with ``rb`` the smallest of 1, 2, 4 whose region spans at least 6 shell cells
    (its halo of one cell then costs at most 1.8x its cells; explicit sources: 2)."""
    gs = source.sample()
    if len(gs):
        lo, hi = candidates.support_boxes(gs.mean, gs.frame, gs.scale, gs.truncation)
        cell = cell_factor * float(np.median(np.max(hi - lo, axis=1)))
    else:
        cell = 1.0
    h = getattr(source, "h", None)
    rb = 2 if h is None else next((r for r in (1, 2, 4) if r * BRICK * cell >= 6 * h), 4)
    lo, hi = source.bounds()
    return make_lattice(lo, hi, max(cell, 1e-9), rb, max_bricks)


# ------------------------------------------------------------------------------ sources
@dataclass
class Found:
    """Gaussians of a batch of regions: ``gs`` (local coordinates) and their ``uid`` (n, 2)
    uint32, each row once (a row may belong to several of the batch's regions)."""

    gs: GaussianSet
    uid: np.ndarray


class ExplicitSource:
    """A ``GaussianSet`` given whole, in local coordinates: a region's records are the
    Gaussians whose padded boxes reach it; uid (index in the set, 0)."""

    def __init__(self, gs: GaussianSet):
        self.gs = gs
        self.lo, self.hi = candidates.support_boxes(gs.mean, gs.frame, gs.scale,
                                                    gs.truncation)
        self._index = None

    def __len__(self):
        return len(self.gs)

    @property
    def one_colour(self) -> bool:
        return bool(len(self.gs) == 0 or np.all(self.gs.colour == self.gs.colour[:1]))

    @property
    def has_sheets(self) -> bool:
        return bool(np.any(self.gs.flat))

    @property
    def truncation(self) -> float:
        return float(self.gs.truncation)

    def bounds(self):
        if len(self.gs) == 0:
            return np.zeros(3), np.ones(3)
        return self.lo.min(0), self.hi.max(0)

    def sample(self) -> GaussianSet:
        return self.gs

    def all_gaussians(self) -> GaussianSet:
        return self.gs

    def _regions_of(self, lattice):
        """CSR region -> Gaussian indices (built once per lattice)."""
        if self._index is None or self._index[0] != lattice:
            r0, r1 = lattice.region_ranges(self.lo - lattice.pad, self.hi + lattice.pad)
            g, rijk = candidates.pairs(r0, r1)
            rid = lattice.region_id(rijk)
            order = np.argsort(rid, kind="stable")
            keys, first = np.unique(rid[order], return_index=True)
            self._index = (lattice, keys, np.append(first, len(order)), g[order])
        return self._index[1:]

    def occupied(self, lattice) -> np.ndarray:
        """The regions that hold Gaussians (exactly)."""
        return self._regions_of(lattice)[0]

    def gaussians(self, lattice, regions) -> Found:
        keys, start, g = self._regions_of(lattice)
        pos = np.searchsorted(keys, regions)
        ok = (pos < len(keys)) & (keys[np.minimum(pos, len(keys) - 1)] == regions) \
            if len(keys) else np.zeros(len(regions), bool)
        rows = [g[start[p]:start[p + 1]] for p in pos[ok]]
        idx = np.unique(np.concatenate(rows)) if rows else np.zeros(0, np.int64)
        uid = np.stack([idx.astype(np.uint32), np.zeros(len(idx), np.uint32)], 1)
        return Found(self.gs.subset(idx), uid)


@dataclass
class Definition:
    """What a shell is made from: the mesh (its space), the ``[shell]`` parameters, the
    kernel, the parsed fields (``shell.parse_fields``), the profile image and the time the
    fields are baked at."""

    mesh: object
    params: imp_mod.ShellParams
    kernel: object
    field_defs: dict
    profile: np.ndarray
    time: float | None = None


def definition(scene, time: float | None = None) -> Definition:
    """The ``Definition`` of a procedural ``scene.Scene`` (its mesh loaded, fields parsed),
    without its cells: what render-time generation starts from. Errors name the scene's
    keys as ``Scene.noise`` does (a field that does not parse, a kernel that outgrows its
    cell)."""
    from .model.fields import FieldError
    from .model.shell import CellSizeError, parse_fields
    mesh = scene.load_mesh()
    params, kernel = scene.params(), scene.kernel()
    try:
        defs = parse_fields(scene.fields, mesh, scene.base_dir, scene.limits)
        if defs["scale"].kind == "constant":
            check_cell_size(params, kernel, float(np.max(defs["scale"].value)))
        profile = scene.profile()
    except (FieldError, CellSizeError) as e:
        raise ValueError(f"{scene.path}: {e}") from None
    t = scene.render.get("time") if time is None else time
    return Definition(mesh, params, kernel, defs, profile, t)


class ProceduralSource:
    """A shell's ``Definition``: the Gaussians of regions are generated from the shell cells
    within one cell of them (a kernel reaches at most one cell from its impulse, docs/MODEL.md
    s9, checked per generated cell), mapped by ``to_world`` (4x4, the mesh space to the
    world: means, L Sigma L^T, masses x |det L|) and shifted by ``-centre``."""

    def __init__(self, definition: Definition, centre=(0.0, 0.0, 0.0), to_world=None):
        self.d = definition
        self.h = float(definition.params.cell_size)
        self.centre = np.asarray(centre, np.float64)
        self.to_world = None if to_world is None or np.allclose(to_world, np.eye(4)) else \
            np.asarray(to_world, np.float64)
        self.mesh = cells_mod.ShellMesh(definition.mesh, self.h, definition.params.height)
        hmax = max(abs(float(v)) for v in definition.params.height)
        # impulses lie within reach + sqrt(3)/2 h of the surface, supports within h of them
        self.margin = hmax + np.sqrt(3.0) * self.h + self.h
        self.generated = {"cells": 0, "impulses": 0, "gaussians": 0}

    @property
    def one_colour(self) -> bool:
        """Every Gaussian the same colour (the kernel's are, and the colour field is a
        constant)."""
        c = np.asarray(self.d.kernel.colour)
        f = self.d.field_defs.get("colour")
        return bool(np.all(c == c[:1]) and (f is None or f.kind == "constant"))

    @property
    def has_sheets(self) -> bool:
        return bool(np.any(np.asarray(self.d.kernel.scale)[:, 2] == 0))

    @property
    def truncation(self) -> float:
        return float(self.d.params.truncation)

    def _world_box(self, lo, hi):
        """Local-space boxes of mesh-space boxes (the bounds of their mapped corners)."""
        if self.to_world is None:
            return lo - self.centre, hi - self.centre
        c = np.stack(np.meshgrid(*zip(lo, hi), indexing="ij"), -1).reshape(-1, 3)
        w = c @ self.to_world[:3, :3].T + self.to_world[:3, 3]
        return w.min(0) - self.centre, w.max(0) - self.centre

    def _mesh_box(self, lo, hi):
        """Mesh-space bounds of local-space boxes (lo, hi) (3,)."""
        c = np.stack(np.meshgrid(*zip(lo, hi), indexing="ij"), -1).reshape(-1, 3) \
            + self.centre
        if self.to_world is not None:
            inv = np.linalg.inv(self.to_world)
            c = c @ inv[:3, :3].T + inv[:3, 3]
        return c.min(0), c.max(0)

    def bounds(self):
        V = self.mesh.V
        return self._world_box(V.min(0) - self.margin, V.max(0) + self.margin)

    def occupied(self, lattice) -> np.ndarray:
        """Regions that may hold Gaussians (a superset; a generated region may turn out
        empty): those within the margin of a triangle, by the triangle's bounding box grown
        by the margin and by its plane (a region whose box lies farther than the margin from
        the triangle's plane, on either side, holds none of its Gaussians)."""
        tri = self.mesh.V[self.mesh.F]
        out = []
        for a in range(0, len(tri), 1 << 15):
            t = tri[a:a + (1 << 15)]
            lo, hi = t.min(1) - self.margin, t.max(1) + self.margin
            if self.to_world is not None:
                lo, hi = zip(*[self._world_box(l, h) for l, h in zip(lo, hi)])
                lo, hi = np.asarray(lo), np.asarray(hi)
                n = None                   # (the plane test in the mesh's space: skipped)
            else:
                lo, hi = lo - self.centre, hi - self.centre
                n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
                n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
            r0, r1 = lattice.region_ranges(lo, hi)
            k, rijk = candidates.pairs(r0, r1)
            if n is not None:
                c = np.asarray(lattice.origin) + (rijk + 0.5) * lattice.side
                dist = np.abs(np.einsum("ij,ij->i", n[k], c - (t[k, 0] - self.centre)))
                near = dist <= self.margin + 0.5 * lattice.side * np.abs(n[k]).sum(1)
                rijk = rijk[near]
            out.append(np.unique(lattice.region_id(rijk)))
        return np.unique(np.concatenate(out)) if out else np.zeros(0, np.int64)

    def sample(self) -> GaussianSet:
        """The Gaussians of up to ``SAMPLE_CELLS`` shell cells spread over the surface (the
        mesh's triangle centroids, evenly strided): for the median box side."""
        F = self.mesh.F
        pick = np.linspace(0, len(F) - 1, min(len(F), SAMPLE_CELLS)).astype(np.int64)
        cen = self.mesh.V[F[pick]].mean(1)
        ijk = np.unique(np.floor(cen / self.h).astype(np.int64), axis=0)
        parts = [self._cells_gaussians(self.mesh.cells_in(c, c))[0] for c in ijk]
        parts = [p for p in parts if len(p)]
        return GaussianSet.concat(parts) if parts else _no_gaussians(self.d.params.truncation)

    def all_gaussians(self) -> GaussianSet:
        """Every Gaussian of the shell at once (what render-time generation avoids; for
        renderers that need them all, such as ``volpath``)."""
        p = self.d.params
        cells = cells_mod.shell_cells(self.d.mesh, self.h, p.height)
        return self._cells_gaussians(cells)[0]

    def _cells_gaussians(self, cells):
        """(Gaussians in local coordinates, uid (n, 2) uint32) of the impulses of ``cells``."""
        d, p = self.d, self.d.params
        if len(cells) == 0:
            return _no_gaussians(p.truncation), np.zeros((0, 2), np.uint32)
        fields, T = bake_fields(d.field_defs, cells, d.mesh, d.time, p, d.kernel)
        check_cell_size(p, d.kernel, float(np.max(fields["scale"])))
        imp = imp_mod.generate(cells.ijk, self.h, cells.P_local, cells.N, T, fields, p,
                               d.profile, cut=cells.cut, slot=cells.slot)
        gs = imp_mod.to_gaussians(imp, d.kernel, p.truncation)
        self.generated["cells"] += len(cells)
        self.generated["impulses"] += len(imp)
        self.generated["gaussians"] += len(gs)
        G = len(d.kernel)
        ci = imp.cell[gs.impulse]
        ijk = cells.ijk[ci] & 0xFFFF
        lo = (ijk[:, 0] | (ijk[:, 1] << 16)).astype(np.uint32)
        comp = np.arange(len(gs)) % G
        hi = (ijk[:, 2] | (cells.slot[ci] << 16) | (imp.candidate[gs.impulse] << 18)
              | (comp << 25)).astype(np.uint32)
        if self.to_world is not None:
            gs = gs.transformed(self.to_world)
        gs = GaussianSet(gs.mean - self.centre, gs.frame, gs.scale, gs.mass, gs.colour,
                         gs.truncation, gs.impulse)
        return gs, np.stack([lo, hi], 1)

    def gaussians(self, lattice, regions) -> Found:
        """The Gaussians whose padded boxes reach the regions: generated from the shell cells
        within one cell of each region (each cell once)."""
        lo, hi = lattice.region_box(np.asarray(regions, np.int64))
        boxes = [self._mesh_box(a - lattice.pad, b + lattice.pad) for a, b in zip(lo, hi)]
        c0 = np.array([np.floor(m0 / self.h).astype(np.int64) - 1 for m0, _ in boxes])
        c1 = np.array([np.floor(m1 / self.h).astype(np.int64) + 1 for _, m1 in boxes])
        cells = self.mesh.cells_in_boxes(c0.reshape(-1, 3), c1.reshape(-1, 3))
        gs, uid = self._cells_gaussians(cells)
        return Found(gs, uid)


def _no_gaussians(truncation) -> GaussianSet:
    return GaussianSet(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0),
                       np.zeros((0, 3)), truncation, np.zeros(0, np.int64))


def _union(parts, h) -> cells_mod.Cells:
    """The records of several boxes' ``Cells``, each (cell, layer) once, lexicographic."""
    fields = ("ijk", "slot", "P_local", "N", "face", "bary", "distance", "cut")
    cat = {f: np.concatenate([getattr(p, f) for p in parts]) for f in fields}
    key = np.concatenate([cat["ijk"], cat["slot"][:, None]], 1)
    if len(key) == 0:
        return cells_mod.Cells(h, cat["ijk"], cat["P_local"], cat["N"], cat["face"],
                               cat["bary"], cat["distance"], cat["cut"], cat["slot"])
    _, first = np.unique(key, axis=0, return_index=True)       # lexicographic (i, j, k, slot)
    c = {f: v[first] for f, v in cat.items()}
    return cells_mod.Cells(h, c["ijk"], c["P_local"], c["N"], c["face"], c["bary"],
                           c["distance"], c["cut"], c["slot"],
                           sum(p.dropped for p in parts))


# ------------------------------------------------------------------------------ building
@dataclass
class Batch:
    """Built regions: ``regions`` (R,), their records ``gs`` / ``uid`` in CSR ``rec_start``
    (R + 1,), their non-empty bricks (``brick_region`` index into ``regions``,
    ``brick_local`` 0..rb^3 - 1, x fastest), per such brick ``cells`` (B, 512, 2) uint32
    [start, end) of each cell's list in ``items`` (relative to its region's first item,
    CSR ``item_start`` (R + 1,)); ``items`` hold region-local record indices."""

    regions: np.ndarray
    gs: GaussianSet
    uid: np.ndarray
    rec_start: np.ndarray
    brick_region: np.ndarray
    brick_local: np.ndarray
    cells: np.ndarray
    item_start: np.ndarray
    items: np.ndarray

    def region_slices(self, k):
        """(record slice, item slice, brick rows) of the batch's k-th region."""
        rows = np.nonzero(self.brick_region == k)[0]
        return (slice(self.rec_start[k], self.rec_start[k + 1]),
                slice(self.item_start[k], self.item_start[k + 1]), rows)


def build(source, lattice: Lattice, regions) -> Batch:
    """The regions' records and lists (module docstring), vectorized over the batch."""
    regions = np.asarray(regions, np.int64)
    found = source.gaussians(lattice, regions)
    gs, uid = found.gs, found.uid
    lo, hi = candidates.support_boxes(gs.mean, gs.frame, gs.scale, gs.truncation)
    lo, hi = lo - lattice.pad, hi + lattice.pad
    # (record, region) memberships, regions of the batch only
    r0, r1 = lattice.region_ranges(lo, hi)
    g, rijk = candidates.pairs(r0, r1)
    rid = lattice.region_id(rijk)
    pos = np.searchsorted(np.sort(regions), rid)
    sreg = np.sort(regions)
    inb = (pos < len(sreg)) & (sreg[np.minimum(pos, len(sreg) - 1)] == rid)
    g, rid = g[inb], rid[inb]
    k = np.searchsorted(regions[np.argsort(regions)], rid)
    k = np.argsort(regions)[k]                            # index into ``regions``
    # each region's records in Morton order of their means over the bounds of those means
    # (a function of the region alone), ties by uid
    m = gs.mean[g]
    mlo = np.full((len(regions), 3), np.inf)
    mhi = np.full((len(regions), 3), -np.inf)
    np.minimum.at(mlo, k, m)
    np.maximum.at(mhi, k, m)
    top = float((1 << MORTON_BITS) - 1)
    ext = np.maximum((mhi - mlo).max(1), 1e-300)[k][:, None]
    q = np.clip((m - mlo[k]) / ext * top, 0, top).astype(np.int64)
    code = morton.interleave(q, MORTON_BITS)
    order = np.lexsort((uid[g, 0], uid[g, 1], code, k))
    g, k = g[order], k[order]
    rec_start = np.searchsorted(k, np.arange(len(regions) + 1))
    local = np.arange(len(g)) - rec_start[k]
    cells, brick_region, brick_local, item_start, items = _lists(
        lattice, regions, gs, g, k, local, lo, hi)
    return Batch(regions, gs.subset(g), uid[g], rec_start, brick_region, brick_local, cells,
                 item_start, items)


def _lists(lattice, regions, gs, g, k, local, lo, hi):
    """Per region of the batch, the lists of its cells (``build``): (cells (B, 512, 2), brick
    region (B,), brick local index (B,), item CSR (R + 1,), items)."""
    res = lattice.res
    rc0 = lattice.region_ijk(regions) * lattice.rb * BRICK          # first cell of a region
    origin = np.asarray(lattice.origin)
    c0, c1 = candidates.cell_ranges(lo[g], hi[g], origin, lattice.cell, res)
    c0 = np.maximum(c0, rc0[k])
    c1 = np.minimum(c1, rc0[k] + lattice.rb * BRICK - 1)
    n = candidates.entries(c0, c1)
    keys, vals = [], []
    done = 0
    for a in _chunks(n, PAIR_CHUNK):
        e, ijk = candidates.pairs(c0[a], c1[a])
        e = e + a.start
        out = candidates.outside_support(gs.mean, gs.frame, gs.scale, gs.truncation, g[e],
                                         ijk, origin, lattice.cell, lattice.pad)
        e, ijk = e[~out], ijk[~out]
        rel = ijk - rc0[k[e]]
        b = rel // BRICK
        bl = b[:, 0] + lattice.rb * (b[:, 1] + lattice.rb * b[:, 2])
        cl = rel % BRICK
        cl = cl[:, 0] + BRICK * (cl[:, 1] + BRICK * cl[:, 2])
        # sort key: region, brick, cell, record: a brick's cells in order, lists in order
        keys.append(((k[e] * lattice.rb ** 3 + bl) * CELLS + cl) * (1 << 32) + local[e])
        vals.append(local[e])
        done += len(e)
    key = np.concatenate(keys) if keys else np.zeros(0, np.int64)
    order = np.argsort(key, kind="stable")
    key, items = key[order], np.concatenate(vals)[order].astype(np.uint32) if vals else \
        np.zeros(0, np.uint32)
    slot = key >> 32                                   # (region, brick, cell) linear
    rb3 = lattice.rb ** 3
    region_of = slot // (rb3 * CELLS)
    item_start = np.searchsorted(region_of, np.arange(len(regions) + 1))
    bricks, binv = np.unique(slot // CELLS, return_inverse=True)
    cells = np.zeros((len(bricks), CELLS, 2), np.uint32)
    counts = np.bincount(binv.reshape(-1) * CELLS + slot % CELLS,
                         minlength=len(bricks) * CELLS).reshape(len(bricks), CELLS)
    first_b = np.searchsorted(slot // CELLS, bricks)
    base = first_b - item_start[bricks // rb3]          # brick's first item in its region
    end = base[:, None] + np.cumsum(counts, 1)
    cells[:, :, 1] = end
    cells[:, :, 0] = end - counts
    return cells, bricks // rb3, bricks % rb3, item_start, items


def _chunks(n, limit):
    """Slices of consecutive rows whose counts ``n`` sum to at most ``limit`` (one row each
    at least)."""
    cum = np.cumsum(n)
    a = 0
    while a < len(n):
        base = cum[a - 1] if a else 0
        b = max(int(np.searchsorted(cum, base + limit, "right")), a + 1)
        yield slice(a, b)
        a = b
