"""Rendering over regions generated on demand: lanes run, those that met a missing region run
again once it is generated (``pool.RegionPool``), until every lane is through.

A lane's value depends only on its own inputs (its ray and key: every random number is
counter-based, ``streams``) and on the lists it walks (a function of the lattice alone,
``regions``), so a lane run again from its start once its regions are resident gives what it
would have given with every region resident from the start: the image is the same, bit for
bit, whatever the pool's size and whatever was resident when.

Rounds: run the pending lanes (at most ``chunk`` of them), keep the values of those that did
not fault, generate the regions the faulted ones wanted, evicting the least recently used
regions the round did not use. Where the wanted regions do not fit beside the ones the round
used, the next round runs half as many lanes (their working set is smaller); a round that
fits lets the chunk grow back.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi


class BudgetError(MemoryError):
    """The pool cannot hold what one lane needs."""


def run_lanes(pools, n: int, run, log=None):
    """``run(idx) -> (values, faulted)`` over lanes ``idx`` (mi.UInt32) until no lane faults;
    returns the values of every lane 0..n-1 (a tuple of device arrays of width n, each
    value from a round in which its lane did not fault). ``pools``: the ``RegionPool`` of
    every noise the lanes walk."""
    pending = dr.arange(mi.UInt32, n)
    out = None
    chunk = n
    rounds = 0
    while dr.width(pending) > 0:
        rounds += 1
        for p in pools:
            p.begin_pass()
        now = pending if dr.width(pending) <= chunk else \
            dr.gather(mi.UInt32, pending, dr.arange(mi.UInt32, chunk))
        rest = None if dr.width(pending) <= chunk else \
            dr.gather(mi.UInt32, pending, dr.arange(mi.UInt32, chunk, dr.width(pending)))
        values, faulted = run(now)
        values = tuple(values)
        dr.eval(*values, faulted)
        if out is None:
            out = tuple(dr.zeros(type(v), n) for v in values)
        good = dr.compress(~faulted)
        if dr.width(good):
            dst = dr.gather(mi.UInt32, now, good)
            for o, v in zip(out, values):
                dr.scatter(o, dr.gather(type(v), v, good), dst)
        bad = dr.gather(mi.UInt32, now, dr.compress(faulted))
        pending = bad if rest is None else _concat(bad, rest)
        dr.eval(pending, *out)
        if dr.width(pending) == 0:
            break
        fits, served = True, 0
        for p in pools:
            want = p.wanted()
            used = [r for r, t in p.last_use.items() if t == p.now]
            left = p.serve(want, protect=used)
            served += len(want) - len(left)
            fits &= len(left) == 0
        if log is not None:
            log(rounds, dr.width(now), dr.width(bad), served)
        if not fits:
            for p in pools:            # short of room: each walk asks for its nearest only
                p.grid.lookahead = False
            if chunk == 1 and served == 0:
                raise BudgetError("the memory budget cannot hold the regions one path needs "
                                  "(raise --max-memory)")
            chunk = max(1, min(chunk, dr.width(now)) // 2)
        elif served == 0 and dr.width(bad) > 0:
            raise RuntimeError("render-time generation made no progress (a walk wanted a "
                               "region it cannot get): this is a bug, please report it")
        else:
            chunk = min(n, chunk * 2)
    return out if out is not None else ()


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
