"""Shadow rays and last segments of ``shellnoise_path``, and the queue that defers their walks.

A shadow ray's transmittance through the noises, and a path's last segment's, only scales a
light contribution C: nothing on the path depends on it. So the path loop records the ray
and C (``ShadowQueue.put``, a slot per path and depth) instead of walking it, and after the
loop the rays of every path and depth are walked as one batch by persistent lanes
(``ShadowQueue.walk``: ``Tracer.transmittance_queue``); each path then adds C x T. Rays
deeper than the queue's depths are walked in the loop (``transmittance``): the same
estimate, whichever walks it.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from .lit_integrator import NO_SKIP
from .streams import walk_key

QUEUE_DEPTHS = 8              # slots per path when max_depth is unbounded (deeper: in the loop)
QUEUE_DEPTHS_MAX = 64         # a finite max_depth up to this gets a slot at every depth
QUEUE_BYTES = 1 << 30         # above this the walks stay in the loop


@dataclass
class ShadowRay:
    """A light contribution ``C`` that waits for the noises' transmittance along a ray:
    from ``o`` along ``d`` to ``dist``, on lanes ``ok``, ignoring record ``skip_gid`` of
    noise ``skip_owner`` (the sheet the ray leaves; the number of noises: none), its walks
    keyed by ``key``, with Russian roulette below ``exp(lrr)`` (``Tracer.transmittance``;
    None: the closed form)."""
    o: mi.Point3f
    d: mi.Vector3f
    dist: mi.Float
    skip_gid: mi.UInt32
    skip_owner: mi.UInt32
    ok: mi.Bool
    key: mi.UInt32
    C: mi.Color3f
    lrr: mi.Float | None


def transmittance(noises, ray: ShadowRay, checked=False):
    """The noises' transmittance along ``ray``: the product of their closed forms
    (``ray.lrr`` None) or of their unbiased roulette estimates (``Tracer.transmittance``:
    exact where T >= exp(lrr)). ``noises``: objects with a ``tracer``. With ``checked``,
    also the lanes whose walks met a region not resident."""
    T, fault = mi.Float(1.0), mi.Bool(False)
    for j, v in enumerate(noises):
        skip = dr.select(ray.skip_owner == j, ray.skip_gid, NO_SKIP)
        if ray.lrr is None:
            A, f = v.tracer.depth(ray.o, ray.d, ray.dist, ray.ok, skip, checked=True)
            T *= dr.exp(-A)
        else:
            T_j, f = v.tracer.transmittance(ray.o, ray.d, ray.dist, walk_key(ray.key, j),
                                            ray.ok, skip, ray.lrr, checked=True)
            T *= T_j
        fault |= f
    return (T, fault) if checked else T


class ShadowQueue:
    """Light contributions waiting for the noises' transmittance along their shadow ray (or
    last segment): slot depth x n + lane, written inside the path loop (``put``), walked
    after it (``walk``). Out of the loop, the walks of every path and depth are one batch,
    walked by persistent lanes (``Tracer.transmittance_queue``) instead of inside the SIMD
    packets of paths that found them."""

    BYTES = 4 * 14 + 1                 # o, d, C (3 each), dist, lrr, gid, owner, key; on

    def __init__(self, n, depths, all_slots):
        self.n, self.depths, self.all_slots = n, depths, all_slots
        m = n * depths
        # 3-vectors as flat arrays of 3 m floats (scatter targets are 1D; gathered as AoS);
        # only ``on`` is cleared: a slot's other fields are read only where it is on
        self.o, self.d, self.C = (dr.empty(mi.Float, 3 * m) for _ in range(3))
        self.dist, self.lrr = dr.empty(mi.Float, m), dr.empty(mi.Float, m)
        self.gid, self.owner, self.key = (dr.empty(mi.UInt32, m) for _ in range(3))
        self.on = dr.zeros(mi.Bool, m)
        self.lane = dr.arange(mi.UInt32, n)
        self.n_opaque = dr.opaque(mi.UInt32, n)    # not a literal: one kernel for every n

    @classmethod
    def of_wavefront(cls, n, max_depth):
        """The queue of a wavefront of n paths: a slot per path and depth for every depth a
        path can reach (finite ``max_depth``), else for the first ``QUEUE_DEPTHS``; None
        (every walk in the loop) where it would exceed ``QUEUE_BYTES``."""
        every_depth = max_depth < QUEUE_DEPTHS_MAX
        depths = max_depth if every_depth else QUEUE_DEPTHS
        if n * depths * cls.BYTES > QUEUE_BYTES:
            return None
        return cls(n, depths, all_slots=every_depth)

    def put(self, depth, ray: ShadowRay):
        """Record ``ray`` at ``depth`` (lanes ``ray.ok`` and depths the queue holds)."""
        ok = mi.Bool(ray.ok) & (depth < self.depths)
        slot = depth * self.n_opaque + self.lane
        for target, value in ((self.o, mi.Point3f(ray.o)), (self.d, mi.Vector3f(ray.d)),
                              (self.dist, ray.dist), (self.gid, ray.skip_gid),
                              (self.owner, ray.skip_owner), (self.key, ray.key),
                              (self.C, mi.Color3f(ray.C)),
                              (self.lrr, 0.0 if ray.lrr is None else ray.lrr), (self.on, True)):
            dr.scatter(target, value, slot, ok)

    def fields(self):
        """Every array of the queue (to evaluate with the loop's image, in one kernel)."""
        return (self.on, self.o, self.d, self.dist, self.gid, self.owner, self.key, self.C,
                self.lrr)

    def walk(self, noises, roulette):
        """Walk the queued rays with each noise's ``Tracer.transmittance_queue`` (with
        Russian roulette where ``roulette``); returns (each path's sum of C x T over its
        depths, the paths one of whose rays met a region not resident)."""
        idx = dr.compress(self.on)
        out = dr.zeros(mi.Color3f, self.n)
        fault = dr.zeros(mi.Bool, self.n)
        if dr.width(idx) == 0:
            return out, fault
        o, d = dr.gather(mi.Point3f, self.o, idx), dr.gather(mi.Vector3f, self.d, idx)
        dist, key = dr.gather(mi.Float, self.dist, idx), dr.gather(mi.UInt32, self.key, idx)
        gid, owner = dr.gather(mi.UInt32, self.gid, idx), dr.gather(mi.UInt32, self.owner, idx)
        lrr = dr.gather(mi.Float, self.lrr, idx) if roulette else None
        dr.eval(o, d, dist, key, gid, owner, lrr)         # one kernel, not one per field
        T, ray_fault = mi.Float(1.0), mi.Bool(False)
        for j, v in enumerate(noises):
            skip = dr.select(owner == j, gid, NO_SKIP)
            T_j, f_j = v.tracer.transmittance_queue(o, d, dist, walk_key(key, j), skip, lrr,
                                                    checked=True)
            T, ray_fault = T * T_j, ray_fault | f_j
        if any(v.tracer.grid.paged for v in noises):       # the path of slot i: i mod n
            dr.scatter(fault, True, idx % self.n_opaque, ray_fault)
        # back to the slots, then each path's depths summed in order (not scatter_reduce:
        # atomics would add them in a varying order, renders not repeatable to the last bit)
        res = dr.empty(mi.Float, 3 * self.n * self.depths)
        dr.scatter(res, dr.gather(mi.Color3f, self.C, idx) * T, idx)
        for k in range(self.depths):
            slot = k * self.n_opaque + self.lane
            out += dr.gather(mi.Color3f, res, slot, dr.gather(mi.Bool, self.on, slot))
        return out, fault
