"""Per-cell candidate lists of Gaussians on a uniform grid, in device arrays, and the 3D-DDA
that walks a ray through it (Amanatides and Woo 1987).

Every Gaussian is listed in every cell that its truncated support's bounding box overlaps
(half-extent r_c sqrt(Sigma_kk) per axis: the exact box of the ellipsoid; the lists are built
by ``mi_shellnoise.candidates``, shared with the realtime ray march) except the box's cells
that the ellipsoid provably misses (``candidates.outside_support``), so the optical depth
of a ray over a cell segment is exactly the sum of its candidates' closed forms over that
segment: the grid decides only which Gaussians are evaluated, never what they contribute.
Storage is sparse, in bricks of 8^3 cells: ``brick_slot`` (one uint32 per brick of the dense
brick grid: the brick's slot among the occupied ones, or EMPTY) and, per occupied brick, CSR
``offsets`` of its 512 cells into ``items`` (uint32 record indices); a shell's empty space
costs 4 bytes per 512 cells, and the walk crosses an empty brick in one step (``advance``:
``brick_exit`` lands where stepping cell by cell would; exact, since its cells list nothing).
Cells are cubes; the default side is ``cell_factor`` (0.6) times the median bounding-box side
of the Gaussians, enlarged when the dense grid would exceed
``max_cells``.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import candidates, morton
from ..model.gaussian import GaussianSet
from .gaussian import NESTED_MODE

# cell side / median support-box side: measured best of 0.35..1.5 on a 3k-Gaussian slab and
# the grass (0.6: 48 ms/spp vs 60 at 1.0; grass 95 vs 150), ~5-15 entries per Gaussian
DEFAULT_CELL_FACTOR = 0.6
BRICK = 8                       # cells per brick side (the shift and mask below assume 8)
EMPTY = candidates.EMPTY


def support_boxes(gs: GaussianSet, centre):
    """(lo, hi) (N, 3) float64 of the truncated supports, relative to ``centre``."""
    return candidates.support_boxes(gs.mean - np.asarray(centre, np.float64), gs.frame,
                                    gs.scale, gs.truncation)


def spatial_order(gs: GaussianSet) -> GaussianSet:
    """``gs`` in Morton (Z-curve) order of the means, 10 bits per axis: the records that one
    cell lists sit near each other in memory, so a walk's gathers touch fewer cache lines
    (the fur bunny's production shot: 0.95x the time of the shell's generation order, which
    is coherent only within an impulse cell). The order is a permutation of the set: a
    Gaussian's index is then its rank in that order (every tracer index is internal)."""
    if len(gs) < 2:
        return gs
    lo, hi = gs.mean.min(0), gs.mean.max(0)          # (each axis over its own extent)
    q = ((gs.mean - lo) / np.maximum(hi - lo, 1e-300) * 1023.0).astype(np.int64)
    return gs.subset(np.argsort(morton.interleave(q, 10), kind="stable"))


def _opaque(v):
    """``v`` in device memory, not a literal of the kernel (``dr.opaque`` of a list needs
    Dr.Jit >= 1.3; this works from 1.2)."""
    dr.make_opaque(v)
    return v


class GridWalk:
    """The 3D-DDA over a lattice of cubic cells in bricks of 8^3 (``d_lo``, ``d_res``,
    ``d_rb``, ``d_inv_cell``), with empty-brick skipping: the walk every tracer uses. A
    subclass supplies ``lookup(cell, active)``: (start, end) of a cell's list, whether its
    brick holds any, and whether its brick is missing (a region not resident yet:
    ``pool.PagedGrid``; never in a ``CandidateGrid``)."""

    paged = False

    @staticmethod
    def go_on(missing):
        """Whether a walk goes on past a missing brick (here: no brick is ever missing)."""
        return mi.Bool(True)

    # ------------------------------------------------------------------ traced helpers

    def dda_start(self, o, d, tmax):
        """Clip the ray to the grid and set up the walk.

        Returns (t, t_exit, cell (Vector3i), t_next (Vector3f), t_step, step (Vector3i)) with
        t_next the ray distance to the next cell face on each axis.
        """
        res = mi.Vector3f(self.d_res)
        p = (o - self.d_lo) * self.d_inv_cell            # grid units
        dl = d * self.d_inv_cell
        nz = dl != 0
        inv = dr.select(nz, dr.rcp(dl), 0.0)
        ta = dr.select(nz, (0.0 - p) * inv, -dr.inf)
        tb = dr.select(nz, (res - p) * inv, dr.inf)
        inside_slab = nz | ((p >= 0) & (p <= res))
        t0 = dr.maximum(dr.max(dr.minimum(ta, tb)), 0.0)
        t1 = dr.minimum(dr.min(dr.maximum(ta, tb)), tmax)
        valid = dr.all(inside_slab) & (t0 < t1)
        pe = p + dl * t0
        cell = dr.clip(mi.Vector3i(dr.floor(pe)), 0, self.d_res - 1)
        pos = dl > 0
        face = mi.Vector3f(cell) + dr.select(pos, 1.0, 0.0)
        t_next = dr.select(nz, (face - p) * inv, dr.inf)
        t_step = dr.select(nz, dr.abs(inv), dr.inf)
        step = dr.select(pos, mi.Vector3i(1), mi.Vector3i(-1))
        return t0, dr.select(valid, t1, t0), cell, t_next, t_step, step

    @staticmethod
    def dda_advance(cell, t_next, t_step, step):
        """Step to the next cell along the axis whose face is nearest."""
        mx = (t_next.x <= t_next.y) & (t_next.x <= t_next.z)
        my = ~mx & (t_next.y <= t_next.z)
        mz = ~mx & ~my
        m = dr.mask_t(mi.Vector3f)(mx, my, mz)
        return dr.select(m, cell + step, cell), dr.select(m, t_next + t_step, t_next)

    @staticmethod
    def brick_exit(cell, t_next, t_step, step):
        """The walk's state once it leaves the current brick of 8^3 cells: (cell, t_next, t_far)
        with t_far the ray distance where it leaves. In an empty brick every cell's candidate
        list is empty, so jumping there is exact: it is where repeated ``dda_advance`` would
        arrive (per axis, the faces crossed before t_far; the exit axis steps into the next
        brick), without visiting the empty cells one by one."""
        loc = cell & 7
        n = dr.select(step > 0, 7 - loc, loc)                 # faces left inside the brick
        moving = t_step < dr.inf
        nf = mi.Vector3f(n)
        T = dr.select(moving, t_next + nf * dr.select(moving, t_step, 0.0), dr.inf)
        t_far = dr.min(T)
        before = dr.select(moving, dr.ceil((t_far - t_next) / dr.select(moving, t_step, 1.0)),
                           0.0)
        k = dr.select(T <= t_far, nf + 1.0, dr.clip(before, 0.0, nf))
        ki = mi.Vector3i(k)
        t_new = dr.select(ki > 0, t_next + k * dr.select(moving, t_step, 0.0), t_next)
        return cell + step * ki, t_new, t_far

    def advance(self, occupied, cell, t_next, t_step, step, t_exit, active=True):
        """One step of the walk with empty-space skipping: (segment end, cell, t_next). In an
        occupied brick the next cell (``dda_advance``); in an empty one the brick's exit, in a
        real branch (``dr.if_stmt``) taken only by packets where some ``active`` lane is in
        an empty brick (0.97x the time of the production shot, where most steps are in
        occupied bricks)."""
        c1, n1 = self.dda_advance(cell, t_next, t_step, step)
        c, n, t_out = dr.if_stmt(
            (cell, t_next, t_step, step, c1, n1), mi.Bool(active) & ~occupied,
            lambda cell, t_next, t_step, step, c1, n1: self.brick_exit(cell, t_next, t_step,
                                                                       step),
            lambda cell, t_next, t_step, step, c1, n1: (c1, n1, dr.min(t_next)),
            label="brick_exit", mode=NESTED_MODE)
        return dr.minimum(t_out, t_exit), c, n

    def enter(self, cell, t_next, t_step, step, t_exit, active=True):
        """A walk entering ``cell``: (start, end) of its list, the end of its segment, and
        the walk's next cell and t_next (``cell_range``, then ``advance``). A brick that is
        not resident reads as empty: a lane that meets one is to be run again once it is
        (``pool``); ``enter_checked`` also says which lanes met one."""
        return self.enter_checked(cell, t_next, t_step, step, t_exit, active)[:5]

    def enter_checked(self, cell, t_next, t_step, step, t_exit, active=True):
        """``enter``'s values and the lanes whose cell's brick is not resident."""
        start, end, occ, miss = self.lookup(cell, active)
        t_out, cell_n, t_next = self.advance(occ, cell, t_next, t_step, step, t_exit, active)
        return start, end, t_out, cell_n, t_next, miss

    def in_grid(self, cell):
        return dr.all((cell >= 0) & (cell < self.d_res))


class CandidateGrid(GridWalk):
    """Dense uniform grid with CSR candidate lists (host build in numpy, device arrays)."""

    def __init__(self, gs: GaussianSet, centre=(0, 0, 0), cell: float | None = None,
                 cell_factor: float = None, max_cells: int = 1 << 27):
        cell_factor = DEFAULT_CELL_FACTOR if cell_factor is None else cell_factor
        lo, hi = support_boxes(gs, centre)
        if len(gs) == 0:
            lo, hi = np.zeros((1, 3)), np.ones((1, 3))
        if cell is None:
            side = np.max(hi - lo, axis=1)
            cell = cell_factor * float(np.median(side))
        # Pad every box (a sheet's has zero thickness) by more than float32 rounding of the
        # walk, so a Gaussian on or near a cell face is listed on both sides: the segment that
        # holds its jump then always lists it, and the walk never ends exactly on a sheet.
        eps = 1e-4 * cell + 4e-7 * float(np.abs(np.concatenate([lo, hi])).max())
        lo, hi = lo - eps, hi + eps
        blo, bhi = lo.min(0), hi.max(0)
        ext = bhi - blo
        cell = max(float(cell), float(ext.max()) / 4096)
        while np.prod(np.ceil(ext / cell)) > max_cells:
            cell *= 1.25
        blo, res = candidates.lattice(lo, hi, cell)
        self.cell, self.res, self.lo = cell, res, blo
        c0, c1 = candidates.cell_ranges(lo[:len(gs)], hi[:len(gs)], blo, cell, res)
        g, ijk = candidates.pairs(c0, c1)
        self.entries_box = int(len(g))
        if len(gs):          # box cells the ellipsoid provably misses: dropped, exactly
            out = candidates.outside_support(gs.mean - np.asarray(centre, np.float64),
                                             gs.frame, gs.scale, gs.truncation, g, ijk, blo,
                                             cell, eps)
            g, ijk = g[~out], ijk[~out]
        brick_slot, offsets, items, counts = candidates.brick_lists(g, ijk, res, BRICK)
        rb = (res + BRICK - 1) // BRICK                                  # brick grid
        occupied = np.count_nonzero(brick_slot != EMPTY)
        self.entries = int(len(items))
        self.ncells = int(np.prod(res))
        self.bricks, self.occupied = int(np.prod(rb)), int(occupied)
        self.max_per_cell = int(counts.max()) if len(counts) else 0
        self.offsets = mi.UInt32(offsets)
        self.brick_slot = mi.UInt32(brick_slot)
        self.items = mi.UInt32(items)
        self.d_rb = _opaque(mi.Vector3i(*[int(v) for v in rb]))
        self.d_lo = _opaque(mi.Point3f(*[float(v) for v in blo]))
        self.d_res = _opaque(mi.Vector3i(*[int(v) for v in res]))
        self.d_inv_cell = dr.opaque(mi.Float, 1.0 / cell)

    @property
    def nbytes(self) -> int:
        return 4 * (self.bricks + self.occupied * BRICK ** 3 + 1 + self.entries)

    def stats(self) -> dict:
        return {"cells": self.ncells, "res": self.res.tolist(), "cell": self.cell,
                "bricks": self.bricks, "occupied_bricks": self.occupied,
                "entries": self.entries, "entries_box": self.entries_box,
                "max_per_cell": self.max_per_cell,
                "bytes": self.nbytes}

    def cell_range(self, cell, active=True, occupancy=False):
        """[start, end) of the candidate list of ``cell`` (Vector3i, inside the grid); with
        ``occupancy``, also whether its brick holds any candidates."""
        b = cell >> 3
        slot = dr.gather(mi.UInt32, self.brick_slot,
                         mi.UInt32(b.x + self.d_rb.x * (b.y + self.d_rb.y * b.z)), active)
        occ = mi.Bool(active) & (slot != EMPTY)
        loc = cell & 7
        gi = slot * (BRICK ** 3) + mi.UInt32(loc.x + BRICK * (loc.y + BRICK * loc.z))
        start = dr.gather(mi.UInt32, self.offsets, gi, occ)
        end = dr.gather(mi.UInt32, self.offsets, gi + 1, occ)
        if occupancy:
            return dr.select(occ, start, 0), dr.select(occ, end, 0), occ
        return dr.select(occ, start, 0), dr.select(occ, end, 0)

    def lookup(self, cell, active=True):
        """``cell_range`` with occupancy, and no brick missing."""
        return (*self.cell_range(cell, active, occupancy=True), mi.Bool(False))
