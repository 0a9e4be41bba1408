"""Rendering over regions generated on demand: lanes run, those that met a missing region run
again once it is generated (``pool.RegionPool``), until every lane is through.

A lane's value depends only on its own inputs (its ray and key: every random number is
counter-based, ``streams``) and on the lists it walks (a function of the lattice alone,
``regions``), so a lane run again from its start once its regions are resident gives what it
would have given with every region resident from the start: the image is the same, bit for
bit, whatever the pool's size and whatever was resident when.

Lanes go in chunks (consecutive lanes: the wavefront is in Morton pixel order, so a chunk is
a block of the image). A chunk's lanes run in rounds until all are through: after a round,
the regions its faulted lanes asked for are generated, evicting the least recently used
regions that no lane of the chunk has used since the chunk began. Where they do not fit
beside those, the record of use starts again with the lanes still running (those through
free theirs), and if that was so already the chunk is halved (the first half goes on, the
rest waits); a chunk that gets through lets the next one be twice as large. One lane whose
regions cannot all be resident at once is a ``BudgetError``.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi


MAX_CHUNK = 1 << 18           # lanes at most in a chunk (the first round asks for all it meets)


class BudgetError(MemoryError):
    """The pool cannot hold what one lane needs."""


def run_lanes(pools, n: int, run, log=None):
    """``run(idx) -> (values, faulted)`` over lanes ``idx`` (mi.UInt32) until no lane faults;
    returns the values of every lane 0..n-1 (a tuple of device arrays of width n, each
    value from a round in which its lane did not fault). ``pools``: the ``RegionPool`` of
    every noise the lanes walk; ``log(round, lanes run, faulted, regions generated)``."""
    state = _Lanes(n)
    chunk, rounds = min(n, MAX_CHUNK), 0
    while state.pending_count:
        lanes = state.take(chunk)
        epoch = [p.now + 1 for p in pools]           # use is counted from the next pass
        epoch_lanes = dr.width(lanes)
        while dr.width(lanes):
            rounds += 1
            for p in pools:
                p.begin_pass()
            values, faulted = run(lanes)
            lanes = state.keep(lanes, values, faulted)
            if not dr.width(lanes):
                break
            fits, served = _serve(pools, epoch)
            if log is not None:
                log(rounds, state.last_run, dr.width(lanes), served)
            if fits:
                if served == 0:
                    raise RuntimeError("render-time generation made no progress (lanes "
                                       "faulted but asked for nothing new): this is a bug, "
                                       "please report it")
                continue
            for p in pools:            # short of room: each walk asks for its nearest only
                p.grid.lookahead = False
            if epoch_lanes > dr.width(lanes):    # what lanes now through used is free again
                pass
            elif dr.width(lanes) > 1:
                lanes = state.split(lanes)
                chunk = dr.width(lanes)
            elif served == 0:
                raise BudgetError("the memory budget cannot hold the regions one path needs "
                                  "(raise --max-memory)")
            epoch = [p.now + 1 for p in pools]
            epoch_lanes = dr.width(lanes)
        chunk = min(n, MAX_CHUNK, 2 * chunk)
    return state.out


def _serve(pools, epoch):
    """Generate what the last round's walks asked for, protecting what the chunk used since
    its epoch: (everything fitted, regions generated)."""
    fits, served = True, 0
    for p, e in zip(pools, epoch):
        want = p.wanted()
        used = [r for r, t in p.last_use.items() if t >= e]
        before = p.stats["regions generated"] + len(p.empty_regions)
        left = p.serve(want, protect=used)
        served += p.stats["regions generated"] + len(p.empty_regions) - before
        fits &= len(left) == 0
    return fits, served


class _Lanes:
    """The lanes of a ``run_lanes`` call: the values of those through (``out``) and the
    pending ones (a queue of lane indices, in order)."""

    def __init__(self, n):
        self.n, self.out = n, None
        self.queue = dr.arange(mi.UInt32, n)
        self.last_run = 0

    @property
    def pending_count(self) -> int:
        return dr.width(self.queue)

    def take(self, k):
        """The next ``k`` pending lanes (removed from the queue)."""
        m = dr.width(self.queue)
        k = min(k, m)
        lanes = dr.gather(mi.UInt32, self.queue, dr.arange(mi.UInt32, k))
        self.queue = dr.gather(mi.UInt32, self.queue, dr.arange(mi.UInt32, k, m)) if k < m \
            else dr.zeros(mi.UInt32, 0)
        return lanes

    def keep(self, lanes, values, faulted):
        """Store the values of the lanes that did not fault; returns the faulted ones."""
        values = tuple(values)
        dr.eval(*values, faulted)
        self.last_run = dr.width(lanes)
        if self.out is None:
            self.out = tuple(dr.zeros(type(v), self.n) for v in values)
        good = dr.compress(~faulted)
        if dr.width(good):
            dst = dr.gather(mi.UInt32, lanes, good)
            for o, v in zip(self.out, values):
                dr.scatter(o, dr.gather(type(v), v, good), dst)
        bad = dr.gather(mi.UInt32, lanes, dr.compress(faulted))
        dr.eval(bad, *self.out)
        return bad

    def split(self, lanes):
        """The first half of ``lanes``; the second half back to the front of the queue."""
        m = dr.width(lanes)
        h = max(1, m // 2)
        rest = dr.gather(mi.UInt32, lanes, dr.arange(mi.UInt32, h, m)) if h < m else None
        if rest is not None:
            self.queue = _concat(rest, self.queue)
        return dr.gather(mi.UInt32, lanes, dr.arange(mi.UInt32, h))


def _concat(a, b):
    """Two UInt32 arrays one after the other."""
    na, nb = dr.width(a), dr.width(b)
    out = dr.empty(mi.UInt32, na + nb)
    if na:
        dr.scatter(out, a, dr.arange(mi.UInt32, na))
    if nb:
        dr.scatter(out, b, dr.arange(mi.UInt32, na, na + nb))
    return out


def gather_lanes(idx, *arrays):
    """The values of lanes ``idx`` of each array (None stays None)."""
    return tuple(None if a is None else dr.gather(type(a), a, idx) for a in arrays)
