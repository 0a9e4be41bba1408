"""The ``shellnoise_path`` integrator: a volumetric path tracer over a whole Mitsuba scene,
its surfaces, BSDFs and emitters, with every ``shellnoise`` object in it traced exactly.

.. pluginparameters::

 * - max_depth
   - |int|
   - Longest path, as in Mitsuba's ``path`` / ``volpath``: 1 shows emitters (and the noise's
     emission) only, 2 adds direct light, -1 is unbounded (Russian roulette ends paths).
     (Default: -1)
 * - rr_depth
   - |int|
   - Depth from which Russian roulette starts, as in ``path``. (Default: 5)
 * - background
   - |rgb|
   - Backdrop radiance seen by camera rays that leave the scene (through the noise); it
     lights nothing (use an environment emitter for that). (Default: 0)
 * - tracking
   - |string|
   - ``mixed``: camera segments in closed form, later segments analog free flights, shadow
     rays and last segments closed-form walks with Russian roulette below
     ``rr_transmittance`` (below); ``closed``: the closed form on every segment and shadow
     ray, no Monte Carlo in any transmittance (a little less variance per sample, more time
     per sample: docs/REFERENCE.md). Both unbiased, tested to agree. (Default: mixed)
 * - rr_transmittance
   - |float|
   - ``mixed``: the transmittance in [0, 1) below which a shadow walk plays Russian roulette
     (``Tracer.transmittance``; 0: none). (Default: 0.75, the most efficient on the production
     shot: docs/PRODUCTION.md)

The noises are the scene's top-level ``shellnoise`` children (``medium.ShellNoiseMedium``: see
its docstring for why a scene object, with dict and XML examples), found by traversing the
scene when the kernel is traced; their albedo, phase, density scale and tint are theirs.

**Estimator** (the loop: ``path_loop.PathLoop``, one stage per step below). Each path segment
(from a vertex to the next surface hit, or to infinity) walks every noise once
(``Tracer.segment_event``): the transmittance T of the segment is the closed form (no Monte
Carlo variance) and an event is drawn exactly. What the segment delivers is added
deterministically: the emitter at its end (an area light, or the environment on escape) times
T, with the MIS weight against the previous vertex's emitter sample (power heuristic, like
``path``); camera rays also add T * background; the noise's emission term (1 - T) c (paper
Eq. 5) where the scene has no emitters. The path then goes on from the noise event with
probability 1 - T and from the surface otherwise, weights T / T and (1 - T) / (1 - T) = 1:
free-flight sampling with exact probabilities. Where the segment escapes (no surface behind),
the event is forced (weight 1 - T), as in ``shellnoise_lit``: nothing is lost to escape after
its light was counted. Several noises are independent media: each draws its own first event
with probability 1 - T_j (analog), the earliest wins.

**Cheaper walks, still unbiased** (``tracking = mixed``). Only camera segments keep the whole
walk, except those that end on a surface that does not emit: they use T only to choose the
next vertex, which the free flight below chooses with the same probabilities. A later segment
is an analog free flight (``Tracer.segment_event``'s analog lanes: an event in each cell with
probability 1 - exp(-tau_k) given none before, the exact distribution; the walk stops at its
event): T is estimated by "no event", the path goes on from the event or the surface, and
ends on escape. A path's last segment needs no event, only T where it delivers light (toward
the environment or an area light), and shadow rays need only T: both are the closed-form
walk with Russian roulette once the running T falls below ``rr_transmittance``
(``Tracer.transmittance``: continue with probability T / t_rr carrying t_rr, else 0; exact
where T >= t_rr).

**Deferred walks.** A shadow ray's transmittance, and a last segment's, only scales a light
contribution: nothing on the path depends on it. So the loop records the ray and its
contribution C (``shadow_queue.ShadowQueue``, a slot per path and depth) instead of walking
it, and after the loop every path's rays are walked as one batch by persistent lanes
(``Tracer.transmittance_queue``); each path then adds C x T, the same estimate as walking it
in the loop. Where the queue would take more than ``shadow_queue.QUEUE_BYTES``, and past
``shadow_queue.QUEUE_DEPTHS`` depths of an unbounded path, the walks stay in the loop.

At a noise event (Gaussian i): throughput times albedo * c_i; one emitter sample
(``scene.sample_emitter_direction``) whose shadow ray carries surface visibility
(``scene.ray_test``) times the transmittance of every noise (an event inside a sheet's thin
slab also sees the light through the rest of the slab: the event's normal depth in the slab
is drawn exactly); the phase is sampled exactly and its value is the pdf for MIS. At a
surface: the BSDF's emitter sample and BSDF sample with MIS, exactly as ``path``, the shadow
ray again times the noise transmittance. Every emitter type works through Mitsuba's own
sampling (area, point, spot, directional, constant, envmap).

**Only what the scene calls for is traced** (Python branches when the kernel is traced,
``choose_kernel``): no emitters and one noise: the ``shellnoise_ea`` kernel itself (surfaces
occlude, black); one noise, no surfaces, no environment, finite max_depth: the
``shellnoise_lit`` kernel itself (identical images, tested); otherwise the loop, without BSDF
code when the scene has no shapes, without escape lookups when it has no environment, without
surface emission when it has no area light, without noise walks when it has no noise (then it
is a plain path tracer, tested against ``path``). The paths run in Morton pixel order
(``ShellNoisePath._packet_order``); since every random number depends on a path's key alone
(``streams``), the image does not depend on that order.

**Phase functions are pluggable**: a noise's ``phase`` object follows ``phase.Phase``'s API:
``needs_axis`` (a Gaussian's long axis is gathered and passed as ``t`` at each event),
``needs_offset`` (an offset ``h`` across the strand is drawn once per event and passed to its
light sample and its scattered direction), ``eval(d, w, t, h)`` (per steradian, a Float or an
rgb that carries a pigment; propagation convention: light travelled along d, leaves along w),
``pdf(d, w, t, h)`` and ``sample(d, u1, u2, t, u3, u4, h) -> (w, weight, pdf)`` with the
adjoint weight eval(-w, -d) / pdf. The light sample uses eval(-l, -d) and the MIS weight
pdf(d, l).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .ea_integrator import _rgb
from .lit_integrator import ShellNoiseLit
from .params import DIFF, check_grad, host, opaque
from .path_loop import Noise, PathLoop
from .shadow_queue import ShadowQueue
from .tracer import lane_key

def scene_noises(scene):
    """The non-empty ``shellnoise`` objects among the scene's top-level children."""
    from .medium import ShellNoiseMedium

    class Collect(mi.TraversalCallback):
        def __init__(self):
            mi.TraversalCallback.__init__(self)
            self.found = []

        def put(self, name, value, flags, cpptype=None):
            if isinstance(value, ShellNoiseMedium) and value not in self.found:
                self.found.append(value)

    cb = Collect()
    scene.traverse(cb)
    for n in cb.found:
        if not n.empty and n.tracer is None:
            raise ValueError("shellnoise_path: a shellnoise object with lookup = 'impulses' "
                             "has no candidate grid to trace (use the default lookup)")
    return [n for n in cb.found if not n.empty]


def choose_kernel(n_noises, has_emitters, emission, has_shapes, has_env, max_depth) -> str:
    """Which kernel ``shellnoise_path`` traces for a scene: ``ea``, ``lit`` or ``path``."""
    if n_noises == 1:
        emission = emission if emission >= 0 else (0.0 if has_emitters else 1.0)
        if not has_emitters and emission == 1.0:
            return "ea"
        if not has_shapes and not has_env and max_depth >= 1:
            return "lit"
    return "path"


class ShellNoisePath(mi.SamplingIntegrator):
    def __init__(self, props=mi.Properties()):
        super().__init__(props)
        self.max_depth = int(props.get("max_depth", -1))
        self.rr_depth = int(props.get("rr_depth", 5))
        self.d_background = opaque(mi.Color3f(_rgb(props, "background")))
        self.background = host(self.d_background)
        self.tracking = str(props.get("tracking", "mixed"))
        if self.tracking not in ("mixed", "closed"):
            raise ValueError(f"shellnoise_path: tracking: expected mixed or closed, got "
                             f"{self.tracking!r}")
        self.rr_transmittance = float(props.get("rr_transmittance", 0.75))
        if not 0.0 <= self.rr_transmittance < 1.0:
            raise ValueError(f"shellnoise_path: rr_transmittance: expected a number in [0, 1), "
                             f"got {self.rr_transmittance}")

    # ------------------------------------------------------------------ dispatch
    def sample(self, scene, sampler, ray, medium=None, active=True):
        noises = scene_noises(scene)
        emitters = scene.emitters()
        emission = noises[0].emission if len(noises) == 1 else -1.0
        branch = choose_kernel(len(noises), len(emitters) > 0, emission,
                               len(scene.shapes()) > 0, scene.environment() is not None,
                               self.max_depth)
        if branch == "ea":
            lit = ShellNoiseLit.of_noise(noises[0], 1, self.d_background, 1.0)
            return lit.sample(scene, sampler, ray, medium, active)
        if branch == "lit":
            n = noises[0]
            emission = n.emission if n.emission >= 0 else (0.0 if emitters else 1.0)
            lit = ShellNoiseLit.of_noise(n, self.max_depth, self.d_background, emission)
            return lit.sample(scene, sampler, ray, medium, active)
        return self._path(scene, sampler, ray, noises, active)

    # ------------------------------------------------------------------ the general loop
    def _path(self, scene, sampler, ray, media, active):
        """The general loop (``path_loop.PathLoop``) over the wavefront, its paths in
        packet order."""
        has_em = len(scene.emitters()) > 0
        noises = [Noise.of(m, has_em) for m in media]
        active = mi.Bool(active)
        key0 = lane_key(sampler, active)
        active_in = active
        order = self._packet_order(scene, dr.width(ray.o)) if noises else None
        if order is not None:      # the paths in packet order (see ``_packet_order``)
            ro, rd = mi.Point3f(ray.o), mi.Vector3f(ray.d)
            dr.eval(ro, rd, key0, active)
            ray = mi.Ray3f(dr.gather(mi.Point3f, ro, order), dr.gather(mi.Vector3f, rd, order))
            key0 = dr.gather(mi.UInt32, key0, order)
            active = dr.gather(mi.Bool, active, order)
        pools = [n.tracer.grid.pool for n in noises if n.tracer.grid.paged]
        if pools:                  # regions generated as the paths reach them
            L = self._paged(scene, noises, ray, key0, active, pools)
        else:
            L = self._loop(scene, noises, key0, dr.width(ray.o)).run(ray, active)[0]
        L = dr.select(active, L, 0.0)
        if order is not None:      # back to the wavefront's order
            out = dr.empty(mi.Float, 3 * dr.width(order))
            dr.scatter(out, L, order)
            L = dr.gather(mi.Color3f, out, dr.arange(mi.UInt32, dr.width(order)))
        return L, active_in, []

    def _loop(self, scene, noises, key0, n):
        """The ``PathLoop`` of a wavefront of n paths with keys ``key0`` (and its shadow
        queue)."""
        queue = None
        if noises and len(scene.emitters()) > 0:
            max_depth = self.max_depth if self.max_depth >= 0 else 2 ** 31 - 1
            queue = ShadowQueue.of_wavefront(n, max_depth)
        return PathLoop(scene, noises, self.max_depth, self.rr_depth, self.d_background,
                        self.tracking, self.rr_transmittance, key0, queue)

    def _paged(self, scene, noises, ray, key0, active, pools):
        """The loop over regions generated on demand (``pager.run_lanes``): paths that
        met a region not resident run again, from their camera ray, once it is."""
        from .pager import gather_lanes, run_lanes
        n = dr.width(ray.o)
        o, d = mi.Point3f(ray.o), mi.Vector3f(ray.d)
        act = dr.full(mi.Bool, True, n) & mi.Bool(active)
        dr.eval(o, d, key0, act)

        def run(idx):
            oo, dd, kk, aa = gather_lanes(idx, o, d, key0, act)
            L, fault = self._loop(scene, noises, kk, dr.width(idx)).run(mi.Ray3f(oo, dd), aa)
            return (L,), fault
        return run_lanes(pools, n, run)[0]

    _orders = {}

    @classmethod
    def _packet_order(cls, scene, n):
        """A permutation of the wavefront's n paths (device UInt32: path i of the loop is
        wavefront lane order[i]) that puts the samples of 2D blocks of pixels together
        (Morton order of the pixels, a pixel's samples in a row), or None. Mitsuba lays out
        the wavefront pixel by pixel along rows, so a SIMD packet of 16 paths at 2 spp is 8
        pixels of a row; in Morton order it is a 4x2 block, whose rays walk nearer cells.
        Any permutation gives the same image (a path's numbers depend on its key alone);
        only the speed depends on it."""
        sensors = scene.sensors()
        if not sensors:
            return None
        w, h = (int(v) for v in sensors[0].film().crop_size())
        if w * h == 0 or n % (w * h):
            return None
        spp = n // (w * h)
        key = (mi.variant(), w, h, spp)
        if key not in cls._orders:
            import numpy as np
            from .. import morton
            pix = np.arange(w * h, dtype=np.int64)
            code = morton.interleave(np.stack([pix % w, pix // w], 1), 16)
            first = np.argsort(code, kind="stable") * spp         # a pixel's first sample
            perm = (first[:, None] + np.arange(spp)).ravel().astype(np.uint32)
            if len(cls._orders) > 8:
                cls._orders.clear()
            cls._orders[key] = mi.UInt32(perm)
        return cls._orders[key]

    def traverse(self, cb):
        cb.put("background", self.d_background, DIFF)

    def parameters_changed(self, keys=[]):
        check_grad("shellnoise_path", "background", self.d_background)
        self.background = host(opaque(self.d_background))

    def aov_names(self):
        return []

    def to_string(self):
        return f"ShellNoisePath[max_depth={self.max_depth}, rr_depth={self.rr_depth}]"


def register():
    mi.register_integrator("shellnoise_path", lambda props: ShellNoisePath(props))
