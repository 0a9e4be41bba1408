"""Render-time generation on the device: the regions of a noise (``mi_shellnoise.regions``)
resident in a pool of device arrays of fixed capacity, generated when a walk first reaches
them, evicted least recently used; and the grid the tracers walk over them (``PagedGrid``).

Device arrays (capacities fixed when the first regions arrive, from the memory budget):

* ``geom`` (``gaussian.ROW`` floats a record; its uid in the two spare floats), ``colour``
  (3), ``axis`` (3, where the phase needs a strand's axis);
* ``items``: the cells' lists, as pool record indices;
* ``cells``: per brick slot, (start, end) in ``items`` of each of its 512 cells' lists;
* ``brick_slot``: per brick of the lattice, ``EMPTY`` (nothing there, ever), ``MISSING``
  (a region not resident: generated, or generated again, when a walk meets it) or its slot;
* ``want``: per region, set by a walk that met it missing; ``stamp``: per region, the last
  pass whose walks used it (least recently used first out).

A region takes one extent of ``geom`` rows and one of ``items`` (first fit among the free
extents, which merge when freed) and a brick slot per non-empty brick. A walk that meets a
missing brick reads it as empty and says so (``GridWalk.enter_checked``); its lane is run
again, from its start, once the region is resident (``pager``), so an image does not depend on
what was resident when (the lists are a function of the lattice alone: ``regions``).
"""
from __future__ import annotations

import bisect

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import regions as regions_mod
from .gaussian import ROW, GaussianRecords, long_axis, records_numpy
from .grid import GridWalk

EMPTY = 0xFFFFFFFF               # a brick with nothing in it (known)
MISSING = 0xFFFFFFFE             # a brick of a region that is not resident
CELL_WORDS = 2 * regions_mod.CELLS
BATCH_REGIONS = 1024             # regions built together (bounds the numpy working set)


class Extents:
    """First-fit allocation of extents of [0, capacity): free extents kept sorted by start
    and merged with their neighbours when released."""

    def __init__(self, capacity: int):
        self.capacity = int(capacity)
        self.starts, self.sizes = [0], [self.capacity]

    @property
    def free(self) -> int:
        return sum(self.sizes)

    def alloc(self, n: int):
        """The start of a free extent of ``n``, or None."""
        if n == 0:
            return 0
        for i, size in enumerate(self.sizes):
            if size >= n:
                start = self.starts[i]
                if size == n:
                    del self.starts[i], self.sizes[i]
                else:
                    self.starts[i] += n
                    self.sizes[i] -= n
                return start
        return None

    def release(self, start: int, n: int):
        if n == 0:
            return
        i = bisect.bisect(self.starts, start)
        if i > 0 and self.starts[i - 1] + self.sizes[i - 1] == start:   # merge left
            i -= 1
            self.sizes[i] += n
        else:
            self.starts.insert(i, start)
            self.sizes.insert(i, n)
        if i + 1 < len(self.starts) and self.starts[i] + self.sizes[i] == self.starts[i + 1]:
            self.sizes[i] += self.sizes.pop(i + 1)
            self.starts.pop(i + 1)


class Resident:
    """One resident region: its extents and brick slots."""

    __slots__ = ("rec", "n_rec", "item", "n_item", "slots", "bricks")

    def __init__(self, rec, n_rec, item, n_item, slots, bricks):
        self.rec, self.n_rec, self.item, self.n_item = rec, n_rec, item, n_item
        self.slots, self.bricks = slots, bricks


class RegionPool:
    """The resident regions of ``source`` (a ``regions`` source) on ``lattice``, in at most
    ``budget`` bytes of device arrays (module docstring)."""

    def __init__(self, source, lattice, budget: int, with_axis: bool = False):
        self.source, self.lattice, self.budget = source, lattice, int(budget)
        self.with_axis = with_axis
        self.rec_floats = ROW + 3 + (3 if with_axis else 0)
        nb = int(np.prod(lattice.brick_res))
        occupied = np.asarray(source.occupied(lattice), np.int64)
        slot = np.full(nb, EMPTY, np.uint32)
        slot[_bricks_of(lattice, occupied).ravel()] = MISSING
        self.occupied = occupied
        self.brick_slot = mi.UInt32(slot)
        self.want = dr.zeros(mi.UInt32, lattice.count)
        self.stamp = dr.zeros(mi.UInt32, lattice.count)
        self.meta_bytes = 4 * (nb + 2 * lattice.count)
        self.resident = {}                         # region -> Resident
        self.last_use = {}                         # region -> pass (host mirror of stamp)
        self.empty_regions = set()
        self.now = 0
        self.d_now = dr.opaque(mi.UInt32, 0)
        self.cap = None                            # (records, items, bricks) once allocated
        # placeholders until the first regions arrive (nothing is resident: never read)
        self.geom, self.colour = dr.zeros(mi.Float, ROW), dr.zeros(mi.Float, 3)
        self.axis = dr.zeros(mi.Float, 3) if with_axis else None
        self.items, self.cells = dr.zeros(mi.UInt32, 1), dr.zeros(mi.UInt32, CELL_WORDS)
        self.stats = {"regions generated": 0, "gaussians generated": 0, "evicted": 0,
                      "peak bytes": 0, "batches": 0, "grown": 0}

    # ------------------------------------------------------------------ capacity
    @property
    def record_bytes(self) -> int:
        return 4 * self.rec_floats

    def nbytes(self) -> int:
        """Bytes of the pool's device arrays (capacity, not use)."""
        if self.cap is None:
            return self.meta_bytes
        r, i, b = self.cap
        return self.meta_bytes + r * self.record_bytes + 4 * i + 4 * CELL_WORDS * b

    def used_bytes(self) -> int:
        """Bytes the resident regions occupy."""
        n_rec = sum(v.n_rec for v in self.resident.values())
        n_item = sum(v.n_item for v in self.resident.values())
        n_b = sum(len(v.slots) for v in self.resident.values())
        return (self.meta_bytes + n_rec * self.record_bytes + 4 * n_item
                + 4 * CELL_WORDS * n_b)

    def _allocate(self, batch, total_regions):
        """First capacities, from the first batch's proportions: what every occupied region
        would need at that rate (x 1.25), or the budget, whichever is less (an array that
        fills first grows while the budget allows: ``_grow``)."""
        nr = max(len(batch.regions), 1)
        per = np.array([max(len(batch.gs), 1), max(len(batch.items), 1),
                        max(len(batch.cells), 1)], np.float64) / nr
        unit = per @ self._unit_bytes()
        avail = max(self.budget - self.meta_bytes, 0)
        regions = min(1.25 * total_regions + 1, avail / max(unit, 1.0))
        self.cap = tuple(int(v) for v in np.maximum(np.floor(per * regions), 1))
        r, i, b = self.cap
        self.geom = dr.zeros(mi.Float, r * ROW)
        self.colour = dr.zeros(mi.Float, 3 * r)
        self.axis = dr.zeros(mi.Float, 3 * r) if self.with_axis else None
        self.items = dr.zeros(mi.UInt32, i)
        self.cells = dr.zeros(mi.UInt32, b * CELL_WORDS)
        self.rec_free, self.item_free = Extents(r), Extents(i)
        self.slot_free = list(range(b - 1, -1, -1))

    def _unit_bytes(self) -> np.ndarray:
        """Bytes of one record, one list item, one brick slot."""
        return np.array([self.record_bytes, 4, 4 * CELL_WORDS], np.float64)

    def _grow(self, kind: int, need: int) -> bool:
        """Grow array ``kind`` (0 records, 1 items, 2 brick slots) to hold ``need`` more, to
        twice its size where the budget allows (the old array is copied: both count while
        the copy lasts); False where the budget does not allow ``need`` more."""
        cap = list(self.cap)
        unit = self._unit_bytes()
        total = self.meta_bytes + float(np.dot(cap, unit))
        room = (self.budget - total - cap[kind] * unit[kind]) / unit[kind]
        add = int(min(max(cap[kind], need), room))
        if add < need:
            return False
        old = cap[kind]
        cap[kind] += add
        self.cap = tuple(cap)
        if kind == 0:
            self.geom = _grown(self.geom, cap[0] * ROW)
            self.colour = _grown(self.colour, cap[0] * 3)
            if self.axis is not None:
                self.axis = _grown(self.axis, cap[0] * 3)
            self.rec_free.release(old, add)
        elif kind == 1:
            self.items = _grown(self.items, cap[1])
            self.item_free.release(old, add)
        else:
            self.cells = _grown(self.cells, cap[2] * CELL_WORDS)
            self.slot_free[:0] = list(range(cap[2] - 1, old - 1, -1))
        self.stats["grown"] = self.stats.get("grown", 0) + 1
        return True

    # ------------------------------------------------------------------ walks' requests
    def begin_pass(self):
        """A new pass of walks: what they use is stamped with it."""
        self.now += 1
        self.d_now = dr.opaque(mi.UInt32, self.now)

    def wanted(self) -> np.ndarray:
        """The regions walks met missing since the last call (and the want flags cleared);
        the stamps read back into ``last_use``."""
        w = np.array(self.want)
        ids = np.nonzero(w)[0]
        if len(ids):
            self.want = dr.zeros(mi.UInt32, self.lattice.count)
        st = np.array(self.stamp)
        for r in self.resident:
            self.last_use[r] = int(st[r])
        return ids

    def complete(self) -> bool:
        """Every occupied region resident (or known empty)."""
        return len(self.resident) + len(self.empty_regions) >= len(self.occupied)

    # ------------------------------------------------------------------ generation
    def serve(self, want, protect=()) -> np.ndarray:
        """Generate the regions ``want`` and make them resident, evicting the least recently
        used regions not in ``protect`` (nor in ``want``) where space runs out. Returns the
        regions that did not fit (empty: all did)."""
        asked = len(want)
        want = np.asarray([r for r in want if r not in self.resident and
                           r not in self.empty_regions], np.int64)
        if asked and len(want) == 0:
            raise RuntimeError("render-time generation: walks asked for regions that are "
                               "resident (a brick of a resident region read as missing): this "
                               "is a bug, please report it")
        if len(want) == 0:
            return want
        keep = set(int(r) for r in protect) | set(int(r) for r in want)
        left = []
        for a in range(0, len(want), BATCH_REGIONS):     # bounded numpy work at a time
            part = want[a:a + BATCH_REGIONS]
            if left:                   # the pool is full: the rest is not even built
                left.extend(int(r) for r in part)
                continue
            left = self._serve_batch(regions_mod.build(self.source, self.lattice, part), keep)
        self.stats["peak bytes"] = max(self.stats["peak bytes"], self.used_bytes())
        return np.asarray(left, np.int64)

    def _serve_batch(self, batch, keep) -> list:
        """Place and upload a built batch; returns the regions that did not fit."""
        self.stats["batches"] += 1
        if self.cap is None:
            self._allocate(batch, len(self.occupied))
        placed, left = [], []
        for k, r in enumerate(batch.regions):
            res = self._place(batch, k, keep)
            if res is None:
                left.append(int(r))
            elif res is not False:
                placed.append((k, res))
        self._upload(batch, placed)
        self.stats["regions generated"] += len(placed)
        self.stats["gaussians generated"] += int(sum(batch.rec_start[k + 1] - batch.rec_start[k]
                                                     for k, _ in placed))
        return left

    def _place(self, batch, k, keep):
        """Extents and slots for region k of ``batch`` (evicting as needed): a ``Resident``,
        False for a region that holds nothing (its bricks marked EMPTY), None if it cannot fit."""
        r = int(batch.regions[k])
        n_rec = int(batch.rec_start[k + 1] - batch.rec_start[k])
        n_item = int(batch.item_start[k + 1] - batch.item_start[k])
        bricks = np.nonzero(batch.brick_region == k)[0]
        if n_rec == 0 or len(bricks) == 0:
            self.empty_regions.add(r)
            self.brick_slot = _scatter_u32(self.brick_slot, _bricks_of(self.lattice, [r]).ravel(),
                                           EMPTY)
            return False
        while True:
            rec = self.rec_free.alloc(n_rec)
            item = self.item_free.alloc(n_item) if rec is not None else None
            if rec is not None and item is not None and len(self.slot_free) >= len(bricks):
                break
            short = 0 if rec is None else 1 if item is None else 2
            if rec is not None:
                self.rec_free.release(rec, n_rec)
            if item is not None:
                self.item_free.release(item, n_item)
            if not self._grow(short, (n_rec, n_item, len(bricks))[short]) and \
                    not self._evict_one(keep):
                return None
        slots = [self.slot_free.pop() for _ in bricks]
        res = Resident(rec, n_rec, item, n_item, slots, bricks)
        self.resident[r] = res
        self.last_use[r] = self.now
        return res

    def _evict_one(self, keep) -> bool:
        """Evict the least recently used resident region not in ``keep``; False if none."""
        cand = [(self.last_use.get(r, 0), r) for r in self.resident if r not in keep]
        if not cand:
            return False
        _, r = min(cand)
        v = self.resident.pop(r)
        self.rec_free.release(v.rec, v.n_rec)
        self.item_free.release(v.item, v.n_item)
        self.slot_free.extend(v.slots)
        self.brick_slot = _scatter_u32(self.brick_slot, _bricks_of(self.lattice, [r]).ravel(),
                                       MISSING)
        self.stats["evicted"] += 1
        return True

    def _upload(self, batch, placed):
        """Scatter the placed regions' records, lists and brick tables into the arrays."""
        if not placed:
            return
        rows, cols, axes, items, rec_dst, item_dst, cell_rows, cell_dst, bidx, bval = \
            ([] for _ in range(10))
        for k, res in placed:
            rs = slice(batch.rec_start[k], batch.rec_start[k + 1])
            its = slice(batch.item_start[k], batch.item_start[k + 1])
            rec_dst.append(res.rec + np.arange(res.n_rec))
            items.append(batch.items[its].astype(np.int64) + res.rec)
            item_dst.append(res.item + np.arange(res.n_item))
            cell_rows.append(batch.cells[res.bricks].astype(np.int64) + res.item)
            cell_dst.append(np.asarray(res.slots, np.int64))
            gb = _brick_ids(self.lattice, int(batch.regions[k]), batch.brick_local[res.bricks])
            bidx.append(gb)
            bval.append(np.asarray(res.slots, np.int64))
            rows.append(rs)
        sel = np.concatenate([np.arange(s.start, s.stop) for s in rows])
        gs = batch.gs.subset(sel)
        r = records_numpy(gs, (0.0, 0.0, 0.0))
        geom = np.zeros((len(gs), ROW), np.float32)
        geom[:, 0:9], geom[:, 9:12] = r["W"], r["mean"]
        geom[:, 12], geom[:, 13] = r["sz"], r["pref"]
        geom[:, 14:16] = batch.uid[sel].view(np.float32)
        dst = np.concatenate(rec_dst)
        self.geom = _scatter_rows(self.geom, geom, dst, ROW)
        self.colour = _scatter_rows(self.colour, r["colour"], dst, 3)
        if self.axis is not None:
            self.axis = _scatter_rows(self.axis, long_axis(gs).astype(np.float32), dst, 3)
        self.items = _scatter_u32(self.items, np.concatenate(item_dst),
                                  np.concatenate(items))
        self.cells = _scatter_rows(self.cells, np.concatenate(cell_rows).reshape(-1, CELL_WORDS),
                                   np.concatenate(cell_dst), CELL_WORDS, mi.UInt32)
        # a resident region's bricks: EMPTY where it lists nothing, else their slots
        self.brick_slot = _scatter_u32(
            self.brick_slot, _bricks_of(self.lattice, [int(batch.regions[k]) for k, _ in
                                                       placed]).ravel(), EMPTY)
        dr.eval(self.brick_slot)
        self.brick_slot = _scatter_u32(self.brick_slot, np.concatenate(bidx),
                                       np.concatenate(bval))
        dr.eval(self.geom, self.colour, self.items, self.cells, self.brick_slot)


def _grown(array, n):
    """A copy of ``array`` at length ``n`` (>= its own; the rest zeros)."""
    out = dr.zeros(type(array), n)
    dr.scatter(out, array, dr.arange(mi.UInt32, dr.width(array)))
    dr.eval(out)
    return out


def _bricks_of(lattice, regions) -> np.ndarray:
    """(R, rb^3) linear brick indices of regions (bricks x fastest within a region)."""
    regions = np.asarray(regions, np.int64).reshape(-1)
    return _brick_ids(lattice, regions[:, None], np.arange(lattice.rb ** 3)[None, :])


def _brick_ids(lattice, region, local) -> np.ndarray:
    """Linear brick indices of bricks ``local`` (0..rb^3 - 1) of ``region`` (broadcast)."""
    rb = lattice.rb
    local = np.asarray(local, np.int64)
    r = lattice.region_ijk(region)
    b = r * rb + np.stack([local % rb, (local // rb) % rb, local // (rb * rb)], -1)
    bx, by, _ = lattice.brick_res
    return b[..., 0] + bx * (b[..., 1] + by * b[..., 2])


def _scatter_u32(target, idx, values):
    """``target`` with ``values`` (scalar or array) written at ``idx`` (host arrays)."""
    idx = np.asarray(idx, np.uint32)
    if len(idx) == 0:
        return target
    vals = np.broadcast_to(np.asarray(values, np.uint32), idx.shape).copy()
    dr.scatter(target, mi.UInt32(vals), mi.UInt32(idx))
    return target


def _scatter_rows(target, rows, dst, width, kind=mi.Float):
    """``target`` with row i of ``rows`` (n, width) written at row ``dst[i]``."""
    dst = np.asarray(dst, np.int64)
    if len(dst) == 0:
        return target
    idx = (dst[:, None] * width + np.arange(width)).ravel().astype(np.uint32)
    np_kind = np.uint32 if kind is mi.UInt32 else np.float32
    dr.scatter(target, kind(np.ascontiguousarray(rows, np_kind).ravel()), mi.UInt32(idx))
    return target


class PagedGrid(GridWalk):
    """The walk of ``GridWalk`` over a ``RegionPool``'s bricks: a brick not resident reads as
    empty and is reported (``lookup``'s fourth value; its region flagged in ``want``); the
    regions a walk uses are stamped with the pool's pass (``track``)."""

    paged = True

    def __init__(self, pool: RegionPool, track: bool = True, lookahead: bool = True):
        lat = pool.lattice
        self.pool, self.track, self.lookahead = pool, track, lookahead
        pool.grid = self
        self.cell, self.res, self.lo = lat.cell, lat.res, np.asarray(lat.origin)
        self.d_rb = mi.Vector3i(*[dr.opaque(mi.Int32, int(v)) for v in lat.brick_res])
        self.d_lo = mi.Point3f(*[dr.opaque(mi.Float, float(v)) for v in lat.origin])
        self.d_res = mi.Vector3i(*[dr.opaque(mi.Int32, int(v)) for v in lat.res])
        self.d_inv_cell = dr.opaque(mi.Float, 1.0 / lat.cell)
        self.d_regions = mi.Vector3i(*[dr.opaque(mi.Int32, int(v)) for v in lat.regions])
        self.shift = {1: 0, 2: 1, 4: 2}[lat.rb]

    @property
    def items(self):
        return self.pool.items

    def go_on(self, missing):
        """Whether a walk goes on past a missing brick: with ``lookahead``, yes (reading it
        as empty: every missing region the rest of its ray crosses is asked for at once);
        without, it stops (its nearest missing region is all it asks for: where the pool
        cannot take them all)."""
        return mi.Bool(True) if self.lookahead else ~missing

    def lookup(self, cell, active=True):
        """(start, end) of the cell's list, whether its brick holds any, whether its brick
        is missing (then its region is flagged in the pool's ``want``)."""
        p = self.pool
        b = cell >> 3
        bi = mi.UInt32(b.x + self.d_rb.x * (b.y + self.d_rb.y * b.z))
        slot = dr.gather(mi.UInt32, p.brick_slot, bi, active)
        occ = mi.Bool(active) & (slot < MISSING)
        miss = mi.Bool(active) & (slot == MISSING)
        rr = b >> self.shift
        rid = mi.UInt32(rr.x + self.d_regions.x * (rr.y + self.d_regions.y * rr.z))
        dr.scatter(p.want, mi.UInt32(1), rid, miss)
        if self.track:                # (an empty brick of a resident region counts: a walk
            dr.scatter(p.stamp, p.d_now, rid, mi.Bool(active) & ~miss)   # needs it resident)
        loc = cell & 7
        base = slot * CELL_WORDS + 2 * mi.UInt32(loc.x + 8 * (loc.y + 8 * loc.z))
        start = dr.gather(mi.UInt32, p.cells, base, occ)
        end = dr.gather(mi.UInt32, p.cells, base + 1, occ)
        return dr.select(occ, start, 0), dr.select(occ, end, 0), occ, miss

    def cell_range(self, cell, active=True, occupancy=False):
        start, end, occ, _ = self.lookup(cell, active)
        return (start, end, occ) if occupancy else (start, end)

    @property
    def nbytes(self) -> int:
        return self.pool.nbytes()

    def stats(self) -> dict:
        return {"cell": self.cell, "res": self.res.tolist(), "regions": self.pool.lattice.count,
                "resident": len(self.pool.resident), **self.pool.stats}


class PoolRecords(GaussianRecords):
    """The records of a ``RegionPool`` behind ``gaussian.GaussianRecords``' interface (what
    the tracer gathers). Look-dev factors apply when a record is read: ``density_scale``
    multiplies every prefactor, ``tint`` every colour (device values: editing them
    recompiles nothing and regenerates nothing)."""

    def __init__(self, pool: RegionPool, truncation: float, one_colour: bool):
        self.pool = pool
        self.truncation = float(truncation)
        self.one_colour = bool(one_colour)
        self.centre = np.zeros(3)
        self.density_scale = dr.opaque(mi.Float, 1.0)
        self.tint = mi.Color3f(*[dr.opaque(mi.Float, 1.0) for _ in range(3)])

    geom = property(lambda self: self.pool.geom)
    axis = property(lambda self: self.pool.axis)

    @property
    def count(self) -> int:
        return sum(v.n_rec for v in self.pool.resident.values())

    @property
    def nbytes(self) -> int:
        return self.pool.nbytes()

    def gather(self, idx, active=True, colour=True, uid=False):
        out = list(super().gather(idx, active, colour, uid))
        out[3] = out[3] * self.density_scale
        return tuple(out)

    def colour_of(self, idx, active=True):
        return dr.gather(mi.Color3f, self.pool.colour, mi.UInt32(idx), active) * self.tint


def paged_tracer(source, budget: int, cell_factor: float | None = None,
                 with_axis: bool = False, one_colour: bool | None = None, lattice=None,
                 track: bool = True):
    """A ``tracer.Tracer`` over a ``RegionPool`` of ``source`` in ``budget`` bytes (the
    lattice of ``regions.choose_lattice`` unless given)."""
    from .tracer import Tracer
    one_colour = source.one_colour if one_colour is None else one_colour
    lat = lattice or regions_mod.choose_lattice(
        source, regions_mod.DEFAULT_CELL_FACTOR if cell_factor is None else cell_factor)
    pool = RegionPool(source, lat, budget, with_axis)
    return Tracer(PoolRecords(pool, source.truncation, one_colour), PagedGrid(pool, track))
