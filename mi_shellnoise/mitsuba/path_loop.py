"""The general loop of ``shellnoise_path`` (the estimator is stated in ``path_integrator``):
one path vertex per iteration of one ``dr.while_loop``, in named stages, as Mitsuba's
``prbvolpath`` and pbrt-v4's ``VolPathIntegrator`` lay theirs out:

1. ``segment``: the ray to the next surface (or to infinity), what its end delivers (an
   emitter, with MIS against the previous vertex's light sample; the backdrop) times the
   transmittance, and the noises' walks along it (the event each draws);
2. ``choose_vertex``: where the path goes on: an event inside the sheet it is in, a noise
   event, the surface, or nowhere;
3. ``noise_vertex`` / ``surface_vertex``: the vertex's throughput and the next direction
   (phase or BSDF sampled exactly);
4. ``light_sample``: one emitter sample from the vertex, of either kind, its contribution
   times visibility and the noises' transmittance (``shadow_queue``);
5. ``roulette``: Russian roulette, as Mitsuba's ``path``.

Which stages exist in the kernel is decided when it is traced (``PathLoop``'s flags: noises,
sheets, shapes, emitters, environment). Every random number comes from the path's key and
its depth (``tracer.uniform``), so a path's numbers do not depend on its lane.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from . import streams
from .gaussian import neg_log_one_minus, one_minus_exp
from .lit_integrator import NO_SKIP
from .params import host
from .shadow_queue import ShadowRay, transmittance
from .streams import uniform

# Mitsuba's power heuristic (``mitsuba/python/ad/integrators/common.py``), reached through
# the module Mitsuba loaded: importing ``mitsuba.ad.integrators`` by that name would run
# Mitsuba's integrator modules a second time and register second copies of their plugins
mis_weight = mi.ad.integrators.common.mis_weight


@dataclass
class Noise:
    """One scene noise as the loop sees it (from a ``medium.ShellNoiseMedium``)."""
    tracer: object           # ``tracer.Tracer``
    sheet: mi.Bool           # per record: a sheet
    phase: object            # ``phase.Phase``
    albedo: mi.Color3f
    emission: float          # scale of paper Eq. 5's emission term (0: none)
    has_sheets: bool

    @classmethod
    def of(cls, medium, has_emitters):
        """The noise of a ``medium.ShellNoiseMedium``; its emission resolved (default: 1
        in a scene without emitters, else 0)."""
        e = medium.emission if medium.emission >= 0 else (0.0 if has_emitters else 1.0)
        return cls(medium.tracer, medium.sheet, medium.phase, medium.albedo, e,
                   medium.flat_count > 0)


@dataclass
class PathState:
    """The loop's state, one path per lane."""
    depth: mi.UInt32
    o: mi.Point3f            # the ray
    d: mi.Vector3f
    beta: mi.Color3f         # throughput
    eta: mi.Float            # product of relative indices of refraction (roulette)
    L: mi.Color3f            # radiance so far
    prev_p: mi.Point3f       # the vertex the ray left (the MIS of an emitter it reaches) ...
    prev_pdf: mi.Float       # ... the pdf of the ray's direction there
    prev_delta: mi.Bool      # ... sampled from a delta lobe (no MIS)
    skip_gid: mi.UInt32      # the sheet the ray leaves, ignored by the walks ...
    skip_owner: mi.UInt32    # ... its noise (the number of noises: none)
    in_sheet: mi.Bool        # the ray starts inside that sheet's thin slab: ...
    sheet_z: mi.Float        # ... at normal optical depth z
    sheet_tau: mi.Float      # ... of the slab's normal depth tau
    sheet_n: mi.Vector3f     # ... its normal
    sheet_col: mi.Color3f    # ... its colour
    active: mi.Bool
    fault: mi.Bool           # a walk met a region not resident: the path is to run again

    @classmethod
    def camera(cls, ray, n_noises, active):
        z = mi.Float(0.0)
        return cls(mi.UInt32(0), mi.Point3f(ray.o), mi.Vector3f(ray.d), mi.Color3f(1.0),
                   mi.Float(1.0), mi.Color3f(0.0), mi.Point3f(ray.o), mi.Float(1.0),
                   mi.Bool(True), mi.UInt32(0), mi.UInt32(n_noises), mi.Bool(False), z, z,
                   mi.Vector3f(0.0, 0.0, 1.0), mi.Color3f(0.0), mi.Bool(active),
                   mi.Bool(False))


@dataclass
class Segment:
    """From the path's vertex to the next surface (or infinity), per lane."""
    si: mi.SurfaceInteraction3f
    hit: mi.Bool             # a surface ends it
    tmax: mi.Float
    rem: mi.Float            # optical depth of the rest of the sheet it starts in
    D: mi.Color3f            # light delivered at its end, before transmittance
    w_T: mi.Bool             # lanes that need only T (the path's last segment)
    w_an: mi.Bool            # lanes walked as analog free flights
    A_ext: mi.Float          # the noises' optical depth (closed-form lanes)
    T_int: mi.Float          # transmittance of the rest of the sheet
    T: mi.Float              # transmittance of the segment (closed-form lanes)
    ev: mi.Bool              # a noise event, drawn ...
    t_ev: mi.Float           # ... at this distance
    col: mi.Color3f          # ... its colour
    gid: mi.UInt32           # ... its record
    owner: mi.UInt32         # ... its noise
    fault: mi.Bool           # a walk met a region not resident


@dataclass
class VertexChoice:
    """Where the path goes on (at most one per lane), with the weight of a forced event."""
    at_int: mi.Bool          # an event inside the sheet it was in
    at_ev: mi.Bool           # a noise event of the segment
    at_srf: mi.Bool          # the surface
    w_noise: mi.Float
    x: mi.Point3f            # the noise vertex


@dataclass
class NoiseVertex:
    """A noise vertex: what its light sample and its continuation need."""
    on: mi.Bool              # lanes at a noise vertex
    light: mi.Bool           # ... that sample a light (throughput > 0)
    beta: mi.Color3f         # throughput at the vertex (albedo x colour applied)
    owner: mi.UInt32
    gid: mi.UInt32
    col: mi.Color3f
    axis: mi.Vector3f        # the Gaussian's long axis (phases that need it)
    h: mi.Float | None       # the offset across a strand (phases that need it)
    in_sheet: mi.Bool        # the vertex lies inside a sheet's thin slab: ...
    z: mi.Float | None       # ... at normal depth z of tau, normal n (scenes with sheets)
    tau: mi.Float | None
    n: mi.Vector3f | None


@dataclass
class SurfaceVertex:
    """A surface vertex: what its light sample needs."""
    light: mi.Bool           # lanes at a surface whose BSDF has a smooth lobe
    beta: mi.Color3f         # throughput before the BSDF sample
    bsdf: object


@dataclass
class LightSample:
    """One emitter sample from a vertex (noise or surface: one per lane)."""
    ok: mi.Bool
    ds: mi.DirectionSample3f
    w_em: mi.Color3f         # emitter value / pdf
    far: mi.Bool             # an infinite emitter
    ray: mi.Ray3f            # the visibility ray
    vis: mi.Bool             # not blocked by a surface


def slab_rem(z, tau, n, d):
    """Optical depth from normal depth z of a sheet (thin slab of normal depth tau) to its
    face along d."""
    mu = dr.dot(d, n)
    rem = dr.select(mu > 0, (tau - z) / dr.maximum(mu, 1e-12), z / dr.maximum(-mu, 1e-12))
    return dr.select(dr.abs(mu) < 1e-12, 1e30, dr.maximum(rem, 0.0))


def phase_sample(phase, d, k, t, h):
    """(direction the path continues along, weight = eval(-w, -d) / pdf, pdf) of a phase
    (``phase.Phase``'s API: ``sample(d, u1, u2, t, u3, u4, h) -> (w, weight, pdf)``)."""
    u1, u2, u3, u4 = (uniform(k, streams.PHASE + i) for i in streams.PATH_PHASE)
    return phase.sample(d, u1, u2, t, u3, u4, h)


class PathLoop:
    """The loop traced for one scene: its flags (what the scene has) decide which stages
    exist in the kernel; ``run`` traces it over a wavefront of camera rays."""

    def __init__(self, scene, noises, max_depth, rr_depth, background, tracking,
                 rr_transmittance, key0, queue):
        emitters = scene.emitters()
        self.scene, self.noises, self.key0, self.queue = scene, noises, key0, queue
        self.nv = len(noises)
        self.single = self.nv == 1
        self.has_em = len(emitters) > 0
        self.has_shapes = len(scene.shapes()) > 0
        self.has_env = scene.environment() is not None
        self.has_area = any(mi.has_flag(e.flags(), mi.EmitterFlags.Surface) for e in emitters)
        self.has_sheets = any(n.has_sheets for n in noises)
        self.need_axis = any(v.phase.needs_axis for v in noises)
        self.need_offset = any(v.phase.needs_offset for v in noises)
        self.bg = background if isinstance(background, mi.Color3f) else mi.Color3f(background)
        self.bg_on = max(host(self.bg)[:3]) > 0     # (traced only where some backdrop shows)
        self.max_depth = max_depth if max_depth >= 0 else 2 ** 31 - 1
        if not self.has_em:            # nothing lights the scene: emission-absorption only
            self.max_depth = 1
        self.rr_depth = rr_depth
        self.mixed = tracking == "mixed" and bool(noises)
        # the last segment of a path only delivers light (no event needed), unless a noise
        # emits (paper Eq. 5's term needs the event)
        self.t_only_ok = not any(v.emission > 0 for v in noises)
        self.log_rr = math.log(rr_transmittance) if self.mixed and rr_transmittance > 0 \
            else None
        self.ctx = mi.BSDFContext()

    def run(self, ray, active):
        """(The radiance of each camera ray, the deferred walks included; the paths whose
        walks met a region not resident: to run again once it is, ``pager``)."""
        state = PathState.camera(ray, self.nv, active)
        state, = dr.while_loop((state,), lambda s: s.active, self.step,
                               label="shellnoise_path")
        L, fault = state.L, state.fault
        if self.queue is not None:        # the loop's image and its queue in one kernel
            dr.eval(L, fault, *self.queue.fields())
            L_q, fault_q = self.queue.walk(self.noises, self.log_rr is not None)
            L, fault = L + L_q, fault | fault_q
        return L, fault

    def step(self, s: PathState):
        """One vertex of every path."""
        k = streams.vertex_key(self.key0, s.depth)
        seg = self.segment(s, k)
        self.fault = seg.fault            # (shadow walks in the loop add theirs)
        L = self.segment_light(s, seg, k)
        ch = self.choose_vertex(s, seg, k)
        nxt = self._carry(s)
        nz = self.noise_vertex(s, seg, ch, k, nxt) if self.noises else None
        sv = self.surface_vertex(s, seg, ch, k, nxt) if self.has_shapes else None
        if not self.has_shapes:
            nxt.prev_p = dr.select(ch.at_int | ch.at_ev, ch.x, s.prev_p)
        if self.has_em and (self.noises or self.has_shapes):
            L += self.light_sample(s, seg, ch, nz, sv, k)
        nxt.L = L
        nxt.depth = s.depth + 1
        nxt.fault = s.fault | self.fault
        nxt.active = self.roulette(s, ch, nxt, k) & ~self.fault
        return (nxt,)

    def _carry(self, s):
        """The next state before a vertex changes it: the ray, pdf and sheet as they were,
        no sheet to skip."""
        return PathState(s.depth, mi.Point3f(s.o), mi.Vector3f(s.d), s.beta, s.eta, s.L,
                         s.prev_p, mi.Float(s.prev_pdf), mi.Bool(s.prev_delta), mi.UInt32(0),
                         mi.UInt32(self.nv), mi.Bool(False), s.sheet_z, s.sheet_tau,
                         s.sheet_n, s.sheet_col, s.active, s.fault)

    def of_owner(self, owner, fn, init):
        """fn(j, noise, mine) of the noise that owns a vertex (a Python loop; one noise: no
        select). ``mine`` (owner == j) must mask every gather fn makes: a Gaussian index
        of one noise is out of another noise's arrays."""
        if self.single:
            return fn(0, self.noises[0], mi.Bool(True))
        out = init
        for j, v in enumerate(self.noises):
            mine = owner == j
            out = dr.select(mine, fn(j, v, mine), out)
        return out

    # ------------------------------------------------------------------ 1. the segment
    def segment(self, s, k):
        """The surface the ray hits, what the segment delivers there, and the noises'
        walks along it (``Tracer.segment_event``: closed form with an exactly drawn event on
        camera segments, analog free flights on later ones, neither on a last segment that
        needs only T; several noises: each fires with probability 1 - T_j, the earliest
        wins)."""
        if self.has_shapes:
            si = self.scene.ray_intersect(mi.Ray3f(s.o, s.d), s.active)
            hit = s.active & si.is_valid()
            tmax = dr.select(hit, si.t, dr.inf)
        else:
            si = dr.zeros(mi.SurfaceInteraction3f)
            hit = mi.Bool(False)
            tmax = mi.Float(dr.inf)
        if self.has_sheets:              # the rest of the sheet the ray starts in
            rem = dr.select(s.in_sheet, slab_rem(s.sheet_z, s.sheet_tau, s.sheet_n, s.d), 0.0)
        else:
            rem = mi.Float(0.0)
        D = self.delivered(s, si, hit)
        last = (s.depth + 1 >= self.max_depth) if self.t_only_ok else mi.Bool(False)
        w_T = s.active & last & dr.any(D != 0)
        # a camera segment that ends on a surface that does not emit needs no T either: its
        # free flight picks the next vertex with the closed form's probabilities and stops
        # at its event (one that escapes keeps the closed form: it forces its event)
        w_an = s.active & ~last & ((s.depth > 0) | (hit & dr.all(D == 0))) if self.mixed \
            else mi.Bool(False)
        w_ex = s.active & ~last & ~w_an
        A_ext, T_ext = mi.Float(0.0), mi.Float(1.0)
        ev, t_ev, col = mi.Bool(False), mi.Float(dr.inf), mi.Color3f(0.0)
        gid, owner, fault = mi.UInt32(0), mi.UInt32(0), mi.Bool(False)
        for j, v in enumerate(self.noises):
            skip = dr.select(s.skip_owner == j, s.skip_gid, NO_SKIP)
            kj = streams.walk_key(k, j)
            A, pick, f_j = v.tracer.segment_event(s.o, s.d, tmax, kj, w_ex, w_an, skip,
                                                  checked=True)
            fault |= f_j
            e_j, t_j, c_j, g_j = v.tracer.event_in(pick, s.o, s.d, kj, w_ex | w_an, skip)
            # (a last segment's T: ``shadow`` below, for every noise at once)
            T_j = dr.select(w_T, 1.0, dr.select(w_an, dr.select(e_j, 0.0, 1.0), dr.exp(-A)))
            if not self.single:       # analog: noise j fires before tmax w.p. 1 - T_j
                e_j &= w_an | (uniform(k, streams.FIRE + j) < one_minus_exp(A))
            take = s.active & e_j & (t_j < t_ev)
            ev |= take
            t_ev = dr.select(take, t_j, t_ev)
            col = dr.select(take, c_j, col)
            gid = dr.select(take, g_j, gid)
            if not self.single:
                owner = dr.select(take, mi.UInt32(j), owner)
            A_ext += A
            T_ext *= T_j
        T_int = dr.exp(-rem)
        return Segment(si, hit, tmax, rem, D, w_T, w_an, A_ext, T_int, T_int * T_ext, ev, t_ev,
                       col, gid, owner, fault)

    def delivered(self, s, si, hit):
        """The emitter at the segment's end (an area light, or the environment on escape)
        with its MIS weight against the previous vertex's light sample (power heuristic),
        and the backdrop seen by camera rays, times the throughput."""
        D = mi.Color3f(0.0)
        if self.has_em and (self.has_area or self.has_env):
            ref = dr.zeros(mi.Interaction3f)
            ref.p = s.prev_p
            if self.has_shapes:
                ds = mi.DirectionSample3f(self.scene, si=si, ref=ref)
                em_on = s.active if self.has_env else hit
                Le = ds.emitter.eval(si, em_on)
            else:                 # only the environment can be reached
                si_env = dr.zeros(mi.SurfaceInteraction3f)
                si_env.wi = -s.d
                si_env.t = dr.inf
                ds = mi.DirectionSample3f(self.scene, si=si_env, ref=ref)
                em_on = mi.Bool(s.active)
                Le = ds.emitter.eval(si_env, em_on)
            pdf_em = self.scene.pdf_emitter_direction(ref, ds, em_on & ~s.prev_delta)
            mis = dr.select(s.prev_delta, 1.0, mis_weight(s.prev_pdf, pdf_em))
            D = dr.select(em_on, s.beta * mis * Le, 0.0)
        if self.bg_on:
            D += dr.select(s.active & ~hit & (s.depth == 0), s.beta * self.bg, 0.0)
        return D

    def segment_light(self, s, seg, k):
        """The radiance after the segment: what it delivers times T (a last segment's walk
        for T queued or walked by ``shadow``), and the noises' emission (paper Eq. 5)."""
        L = s.L + dr.select(seg.w_T, 0.0, seg.T * seg.D)
        if self.t_only_ok:            # the last segment: its light times the noises' T
            lrr = None if self.log_rr is None else dr.select(s.depth == 0, -dr.inf,
                                                             self.log_rr)
            L += self.shadow(ShadowRay(s.o, s.d, seg.tmax, s.skip_gid, s.skip_owner, seg.w_T,
                                       streams.last_key(k), seg.T_int * seg.D, lrr),
                             s.depth)
        for j, v in enumerate(self.noises):
            if v.emission > 0:        # paper Eq. 5's emission (scenes without emitters)
                w = dr.select(seg.w_an, 1.0, one_minus_exp(seg.A_ext)) if self.single else 1.0
                L += dr.select(s.active & seg.ev & (seg.owner == j),
                               s.beta * w * v.emission * seg.col, 0.0)
        return L

    def shadow(self, ray: ShadowRay, depth):
        """C times the noises' transmittance along a shadow ray (or a last segment):
        computed here, or recorded in the queue for the walk after the loop (then 0 here).
        Deferring is exact: nothing on the path depends on this transmittance, it only
        scales a light contribution; one of zero (a light below a surface's horizon) is not
        walked."""
        ray.ok = ray.ok & dr.any(ray.C != 0) & ~self.fault
        if self.queue is not None:
            self.queue.put(depth, ray)
            if self.queue.all_slots:
                return mi.Color3f(0.0)
            ray.ok = ray.ok & (depth >= self.queue.depths)
        T, fault = transmittance(self.noises, ray, checked=True)
        self.fault = self.fault | fault
        return dr.select(ray.ok, ray.C * T, 0.0)

    # ------------------------------------------------------------------ 2. the next vertex
    def choose_vertex(self, s, seg, k):
        """Inside the sheet the ray starts in (probability 1 - T_int), at the segment's
        noise event (T_int (1 - T) on closed-form lanes; drawn already on analog ones), else
        at the surface: free-flight sampling with exact probabilities, weight 1. A segment
        that escapes forces its event (weight p_any: its escape light was counted)."""
        cont = s.active & (s.depth + 1 < self.max_depth)
        at_int, at_ev, w_noise = mi.Bool(False), mi.Bool(False), mi.Float(1.0)
        if self.noises:
            p_int = dr.select(s.in_sheet, one_minus_exp(seg.rem), 0.0)
            if self.single:           # (free flights: ev already drawn analog)
                p_ext = dr.select(seg.ev, seg.T_int * dr.select(
                    seg.w_an, 1.0, one_minus_exp(seg.A_ext)), 0.0)
            else:
                p_ext = dr.select(seg.ev, seg.T_int, 0.0)      # ev already drawn analog
            p_any = p_int + p_ext
            forced = ~seg.hit & (p_any > 0)
            u = uniform(k, streams.CHOICE) * dr.select(forced, p_any, 1.0)
            at_int = cont & s.in_sheet & (u < p_int)
            at_ev = cont & seg.ev & ~at_int & (u < p_any)
            w_noise = dr.select(forced, p_any, 1.0)
        at_srf = cont & seg.hit & ~at_int & ~at_ev
        x = dr.select(at_int, s.o, s.o + seg.t_ev * s.d)
        return VertexChoice(at_int, at_ev, at_srf, w_noise, x)

    # ------------------------------------------------------------------ 3. the vertex
    def noise_vertex(self, s, seg, ch, k, nxt):
        """A noise event (or one inside the sheet the ray was in): throughput times albedo x
        colour (x the forced event's weight), the phase sampled exactly; updates ``nxt``."""
        at_nz = ch.at_int | ch.at_ev
        owner = dr.select(ch.at_int, s.skip_owner, seg.owner)
        gid = dr.select(ch.at_int, s.skip_gid, seg.gid)
        col = dr.select(ch.at_int, s.sheet_col, seg.col)
        alb = self.of_owner(owner, lambda j, v, mine: v.albedo, mi.Color3f(0.0))
        beta = s.beta * ch.w_noise * alb * col
        axis = mi.Vector3f(0.0)
        if self.need_axis:
            axis = self.of_owner(owner, lambda j, v, mine: v.tracer.axis(gid, at_nz & mine) if
                                 v.phase.needs_axis else mi.Vector3f(0.0), axis)
        # a hair event's offset across the strand: one per event, for its light sample and
        # its scattered direction alike
        h = 2.0 * uniform(k, streams.OFFSET) - 1.0 if self.need_offset else None
        nz = NoiseVertex(at_nz, at_nz & dr.any(beta > 0), beta, owner, gid, col, axis, h,
                         mi.Bool(False), None, None, None)
        if self.has_sheets:
            self.sheet_depth(s, seg, ch, k, nz)
        wo, ph_w, ph_pdf = phase_sample(self.noises[0].phase, s.d, k, axis, h)
        ph_w = mi.Color3f(ph_w)
        for j in range(1, self.nv):
            wo_j, w_j, p_j = phase_sample(self.noises[j].phase, s.d, k, axis, h)
            sel = owner == j
            wo, ph_w, ph_pdf = (dr.select(sel, wo_j, wo), dr.select(sel, mi.Color3f(w_j), ph_w),
                                dr.select(sel, p_j, ph_pdf))
        nxt.o = dr.select(at_nz, ch.x, nxt.o)
        nxt.d = dr.select(at_nz, wo, nxt.d)
        nxt.beta = dr.select(at_nz, beta * ph_w, nxt.beta)
        nxt.prev_pdf = dr.select(at_nz, ph_pdf, nxt.prev_pdf)
        nxt.prev_delta = nxt.prev_delta & ~at_nz
        if self.has_sheets:           # a ray leaving a sheet vertex: that sheet is the slab
            nxt.skip_gid = dr.select(at_nz & nz.in_sheet, gid, nxt.skip_gid)
            nxt.skip_owner = dr.select(at_nz & nz.in_sheet, owner, nxt.skip_owner)
            nxt.in_sheet = at_nz & nz.in_sheet
            nxt.sheet_z, nxt.sheet_tau, nxt.sheet_n = nz.z, nz.tau, nz.n
            nxt.sheet_col = dr.select(at_nz, col, s.sheet_col)
        return nz

    def sheet_depth(self, s, seg, ch, k, nz):
        """Where in a sheet's thin slab the vertex lies (sets ``nz.in_sheet, z, tau, n``):
        an event entering a sheet at its normal depth drawn exactly; one inside the sheet
        the ray was in at the next internal event."""
        sheet_ev = ch.at_ev & self.of_owner(seg.owner, lambda j, v, mine: v.tracer.is_sheet(
            seg.gid, ch.at_ev & mine), mi.Bool(False))
        W = self.of_owner(seg.owner, lambda j, v, mine: v.tracer.rec.frame(seg.gid, sheet_ev & mine),
                          mi.Matrix3f(0.0))
        nrm = dr.normalize(mi.Vector3f(W[2, 0], W[2, 1], W[2, 2]))
        tc = self.of_owner(seg.owner, lambda j, v, mine: v.tracer.line_depth(
            seg.gid, s.o, s.d, sheet_ev & mine), mi.Float(0.0))
        mu0 = dr.dot(s.d, nrm)
        tau_perp = tc * dr.abs(mu0)
        u0 = neg_log_one_minus(uniform(k, streams.SHEET_ENTRY) * one_minus_exp(tc))
        z0 = dr.select(mu0 > 0, u0 * mu0, tau_perp + u0 * mu0)
        mu1 = dr.dot(s.d, s.sheet_n)
        u1 = neg_log_one_minus(uniform(k, streams.SHEET_NEXT) * one_minus_exp(seg.rem))
        z1 = dr.clip(s.sheet_z + u1 * mu1, 0.0, s.sheet_tau)
        nz.in_sheet = sheet_ev | ch.at_int
        nz.z = dr.select(ch.at_int, z1, dr.clip(z0, 0.0, tau_perp))
        nz.tau = dr.select(ch.at_int, s.sheet_tau, tau_perp)
        nz.n = dr.select(ch.at_int, s.sheet_n, nrm)

    def surface_vertex(self, s, seg, ch, k, nxt):
        """A surface vertex: the BSDF sampled (as ``path``); updates ``nxt``."""
        si = seg.si
        bsdf = si.bsdf(mi.Ray3f(s.o, s.d))
        sv = SurfaceVertex(ch.at_srf & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth),
                           nxt.beta, bsdf)
        bs, bw = bsdf.sample(self.ctx, si, uniform(k, streams.BSDF),
                             mi.Point2f(uniform(k, streams.BSDF + 1),
                                        uniform(k, streams.BSDF + 2)), ch.at_srf)
        sr = si.spawn_ray(si.to_world(bs.wo))
        nxt.o = dr.select(ch.at_srf, sr.o, nxt.o)
        nxt.d = dr.select(ch.at_srf, sr.d, nxt.d)
        nxt.beta = dr.select(ch.at_srf, nxt.beta * bw, nxt.beta)
        nxt.eta = dr.select(ch.at_srf, nxt.eta * bs.eta, nxt.eta)
        nxt.prev_pdf = dr.select(ch.at_srf, bs.pdf, nxt.prev_pdf)
        nxt.prev_delta = dr.select(ch.at_srf, mi.has_flag(bs.sampled_type,
                                                           mi.BSDFFlags.Delta), nxt.prev_delta)
        nxt.prev_p = dr.select(ch.at_srf, si.p, dr.select(ch.at_int | ch.at_ev, ch.x,
                                                           s.prev_p))
        return sv

    # ------------------------------------------------------------------ 4. light sample
    def light_sample(self, s, seg, ch, nz, sv, k):
        """One emitter sample and one visibility ray per lane, from a noise vertex or a
        surface one (each lane is at most one of them: their numbers are those of the lane's
        kind, so the two kinds share the code and the ray tests); the contribution with its
        MIS weight (phase or BSDF pdf), times the noises' transmittance (``shadow``)."""
        ls = self.emitter_sample(seg, ch, nz, sv, k)
        srf = sv.light if sv is not None else mi.Bool(False)
        C = mi.Color3f(0.0)
        gid, owner = mi.UInt32(0), mi.UInt32(self.nv)
        if nz is not None:
            Tl = mi.Float(1.0)
            if self.has_sheets:       # through the rest of the sheet the vertex is in
                Tl = dr.select(nz.in_sheet, dr.exp(-slab_rem(nz.z, nz.tau, nz.n, ls.ds.d)), 1.0)
            f = self.of_owner(nz.owner, lambda j, v, mine: mi.Color3f(v.phase.eval(
                -ls.ds.d, -s.d, nz.axis, nz.h)), mi.Color3f(0.0))
            pdf_ph = self.of_owner(nz.owner, lambda j, v, mine: v.phase.pdf(s.d, ls.ds.d, nz.axis,
                                                                    nz.h), mi.Float(0.0))
            mis = dr.select(ls.ds.delta, 1.0, mis_weight(ls.ds.pdf, pdf_ph))
            C = dr.select(nz.light, nz.beta * ls.w_em * Tl * f * mis, C)
            gid = dr.select(nz.light, nz.gid, gid)
            owner = dr.select(nz.light, dr.select(nz.in_sheet, nz.owner, self.nv), owner)
        if sv is not None:
            f_val, f_pdf = sv.bsdf.eval_pdf(self.ctx, seg.si, seg.si.to_local(ls.ds.d),
                                            sv.light)
            mis = dr.select(ls.ds.delta, 1.0, mis_weight(ls.ds.pdf, f_pdf))
            C = dr.select(srf, sv.beta * ls.w_em * f_val * mis, C)
        if nz is None:
            return dr.select(ls.ok & ls.vis, C, 0.0)
        dist = dr.select(srf & ls.far, dr.inf, ls.ray.maxt)
        return self.shadow(ShadowRay(ls.ray.o, ls.ray.d, dist, gid, owner, ls.ok & ls.vis,
                                     streams.shadow_key(k), C, self.log_rr), s.depth)

    def emitter_sample(self, seg, ch, nz, sv, k):
        """``scene.sample_emitter_direction`` from the vertex, and its visibility ray."""
        si = seg.si
        ok_n = nz.light if nz is not None else mi.Bool(False)
        srf = sv.light if sv is not None else mi.Bool(False)
        n_ue = dr.select(srf, mi.UInt32(streams.LIGHT_SURFACE), mi.UInt32(streams.LIGHT))
        ue = mi.Point2f(uniform(k, n_ue), uniform(k, n_ue + 1))
        ref = dr.zeros(mi.Interaction3f)      # a noise vertex's: only its point
        ref.p = ch.x
        if sv is not None:                    # a surface's: its interaction
            ref.p = dr.select(srf, si.p, ch.x)
            ref.n = dr.select(srf, si.n, ref.n)
            ref.t = dr.select(srf, si.t, ref.t)
            ref.time = dr.select(srf, si.time, ref.time)
        ok = ok_n | srf
        ds, w_em = self.scene.sample_emitter_direction(ref, ue, False, ok)
        ok &= ds.pdf > 0
        far = mi.has_flag(ds.emitter.flags(), mi.EmitterFlags.Infinite)
        # (Ray3f(o, d, x) would set the time, not maxt: a noise vertex's ray to a lamp tested
        # visibility past the lamp, so an area lamp shadowed itself)
        ray = mi.Ray3f(mi.Ray3f(ch.x, ds.d), dr.select(far, dr.inf, ds.dist * (1 - 1e-4)))
        if sv is not None:
            sr_s = si.spawn_ray_to(ds.p)
            ray = mi.Ray3f(mi.Ray3f(dr.select(srf, sr_s.o, ray.o), dr.select(srf, sr_s.d, ray.d)),
                           dr.select(srf, sr_s.maxt, ray.maxt))
            vis = ~self.scene.ray_test(ray, ok)
        else:
            vis = mi.Bool(True)
        return LightSample(ok, ds, w_em, far, ray, vis)

    # ------------------------------------------------------------------ 5. stopping
    def roulette(self, s, ch, nxt, k):
        """Whether the path goes on: a vertex was found, its throughput is not 0, and it
        survives Russian roulette (as ``path``: from ``rr_depth``, probability
        min(max(beta) eta^2, 0.95), survivors weighted by 1 / q; updates ``nxt.beta``)."""
        act = ch.at_int | ch.at_ev | ch.at_srf
        b_max = dr.max(nxt.beta)
        act &= b_max > 0
        rr = act & (s.depth + 1 >= self.rr_depth)
        q = dr.minimum(b_max * dr.square(nxt.eta), 0.95)
        nxt.beta = dr.select(rr, nxt.beta / dr.select(rr, q, 1.0), nxt.beta)
        return act & (~rr | (uniform(k, streams.ROULETTE) < q))
