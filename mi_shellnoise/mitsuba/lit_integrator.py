"""The ``shellnoise_lit`` integrator: production renders of the noise with light.

.. pluginparameters::

 * - filename, background, cell_factor
   - as ``shellnoise_ea``
 * - albedo
   - |rgb|
   - Single-scattering albedo; an event caused by Gaussian i scatters albedo * c_i (the
     kernel's colour is the pigment). (Default: 0)
 * - emission
   - |float|
   - Scale of the emission-absorption term c_i (paper Eq. 5). (Default: 1 without emitters
     in the scene, 0 with)
 * - phase, g, beta
   - |string|, |float|
   - ``isotropic``, ``hg`` (asymmetry ``g``), ``fibre`` (lobe width ``beta``, aligned with
     each Gaussian's long axis) or ``hair`` (see ``phase``). (Default: isotropic)
 * - eumelanin, pheomelanin, longitudinal_roughness, azimuthal_roughness, scale_tilt, eta
   - |float|
   - ``phase = 'hair'``: the fibre lobes of Chiang et al. 2016 about each Gaussian's long
     axis, with Mitsuba ``hair``'s names and defaults (or ``melanin`` + ``redness``); the
     event's offset across the strand is drawn uniformly per event.
 * - max_depth
   - |int|
   - 1: emission only; 2: + single scattering (one shadow ray per event); > 2: + multiple
     scattering, max_depth - 1 scattering events. (Default: 2)

Only what the scene asks for is traced: no emitter and no albedo gives exactly the
``shellnoise_ea`` kernel; emitters with max_depth 2 add one light sample and one shadow walk
per pixel sample; the bounce loop exists in the kernel only when max_depth > 2 (Python-level
branches, decided when the kernel is traced).

Estimator: the camera ray's first event is drawn exactly as in ``shellnoise_ea`` (conditioned
on an event, weight 1 - T, transmittance exact); at the event a light is sampled by Mitsuba
(``scene.sample_emitter_direction``), its transmittance through the noise is the closed form
(``Tracer.depth``), surfaces occlude by ``scene.ray_test``. A path continues by sampling the
phase function exactly and drawing the next event the same way (forced events weighted by
1 - T, so no path is lost to escape; light escaping to an environment emitter after a bounce
is not added). Sheets: the light reaching an event on a sheet is attenuated by the exact
thin-slab limit of its own optical depth (``_sheet_factor``); a scattered ray leaving a
sheet ignores that sheet (the thin-slab limit of multiple scattering inside one sheet is not
modelled: an approximation for max_depth > 2). Unbiased otherwise; no Russian roulette.

.. code-block:: python

    integ = mi.load_dict({'type': 'shellnoise_lit', 'filename': 'fur_bunny.toml',
                          'albedo': mi.ScalarColor3f(0.8, 0.7, 0.6), 'phase': 'fibre',
                          'max_depth': 4})
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from . import streams
from .ea_integrator import ShellNoiseEA, _rgb
from .gaussian import GaussianRecords, one_minus_exp
from .grid import CandidateGrid, spatial_order
from .params import DIFF, NONDIFF, check_grad, host, opaque, refuse_grad
from .phase import Phase
from .streams import lane_key, uniform
from .tracer import Tracer

NO_SKIP = 0xFFFFFFFF


class ShellNoiseLit(ShellNoiseEA):
    def __init__(self, props=mi.Properties()):
        self.set_albedo(_rgb(props, "albedo"))
        self.emission = float(props.get("emission", -1.0))
        self.phase = Phase.from_props(props)
        self.max_depth = int(props.get("max_depth", 2))
        super().__init__(props)

    def set_albedo(self, rgb):
        """3 floats, or a device Color3f used as it is (a noise's, shared)."""
        self.d_albedo = rgb if isinstance(rgb, mi.Color3f) else opaque(mi.Color3f(rgb))
        self.albedo = host(self.d_albedo)[:3]      # which kernel: scattering or not

    def traverse(self, cb):
        super().traverse(cb)
        cb.put("albedo", self.d_albedo, DIFF)
        for k, v in self.phase.params().items():
            cb.put(k, v, NONDIFF)

    def parameters_changed(self, keys=[]):
        super().parameters_changed(keys)
        for k, v in self.phase.params().items():
            if k in keys:
                refuse_grad("shellnoise_lit", k, v, "phase parameters are read inside the "
                            "walks' symbolic loops")
                opaque(v)
        self.phase.parameters_changed(keys)
        check_grad("shellnoise_lit", "albedo", self.d_albedo)
        self.set_albedo(opaque(self.d_albedo))

    def set_gaussians(self, gs, cell_factor=None):
        if len(gs) == 0:
            return super().set_gaussians(gs, cell_factor)
        self.empty = False
        gs = spatial_order(gs)
        cf = self.cell_factor if cell_factor is None else cell_factor
        rec = GaussianRecords(gs, (0.0, 0.0, 0.0), with_axis=self.phase.needs_axis)
        self.tracer = Tracer(rec, CandidateGrid(gs, (0.0, 0.0, 0.0), cell_factor=cf))
        self.sheet = mi.Bool(np.asarray(gs.flat))
        return self

    @classmethod
    def of_noise(cls, noise, max_depth, background, emission):
        """``shellnoise_lit`` tracing a scene noise (a ``medium.ShellNoiseMedium``: its
        tracer, sheets, albedo and phase) with this ``max_depth``, ``background`` and
        ``emission``: the kernels ``shellnoise_path`` hands a scene to when it needs no
        more (``path_integrator.choose_kernel``)."""
        props = mi.Properties()
        props["max_depth"] = int(max_depth)
        props["emission"] = float(emission)
        props["cell_factor"] = float(noise.cell_factor)
        lit = cls(props)
        lit.set_background(background)
        lit.set_albedo(noise.albedo)          # the noise's device values, not copies
        lit.phase = noise.phase
        lit.tracer, lit.sheet, lit.empty = noise.tracer, noise.sheet, False
        return lit

    def _lights(self, scene):
        return [e for e in scene.emitters() if not e.is_environment()]

    def _axis(self, gid, active):
        """The long axis of record ``gid`` where the phase needs it, else None."""
        return self.tracer.axis(gid, active) if self.phase.needs_axis else None

    def _skip(self, gid, active):
        return dr.select(active & self.tracer.is_sheet(gid, active), gid, NO_SKIP)

    def _sheet_factor(self, gid, o, d, x, wl, active):
        """Exact sheet limit of single scattering: an event inside a thin slab sees the light
        through the rest of the slab. With tau_c, tau_l the sheet's depth along the camera-side
        ray and the light ray, the mean self-attenuation given the event is
        front-lit  tau_c (1 - e^-(tau_c + tau_l)) / ((tau_c + tau_l)(1 - e^-tau_c)),
        back-lit   tau_c (e^-tau_l - e^-tau_c) / ((tau_c - tau_l)(1 - e^-tau_c))
        (the limit of a slab of thickness -> 0 at fixed optical depth). 1 for volumes."""
        sheet = active & self.tracer.is_sheet(gid, active)
        tc = self.tracer.line_depth(gid, o, d, sheet)
        tl = self.tracer.line_depth(gid, x, wl, sheet)
        W = self.tracer.rec.frame(gid, sheet)
        n = mi.Vector3f(W[2, 0], W[2, 1], W[2, 2])           # sheet normal (row Q_2)
        front = dr.dot(d, n) * dr.dot(wl, n) < 0
        ec = one_minus_exp(tc)
        f_front = tc * one_minus_exp(tc + tl) / dr.maximum((tc + tl) * ec, 1e-30)
        diff = tc - tl
        small = dr.abs(diff) < 1e-4 * dr.maximum(tc, 1e-30)
        f_back = dr.select(small, tc * dr.exp(-tc),
                           tc * (dr.exp(-tl) - dr.exp(-tc)) / dr.select(small, 1.0, diff)) / \
            dr.maximum(ec, 1e-30)
        f = dr.select(front, f_front, f_back)
        return dr.select(sheet & (tc > 0), dr.clip(f, 0.0, 1.0), 1.0)

    def _offset(self, key, n):
        """The event's offset h across the strand (hair phase only), uniform in [-1, 1)."""
        return 2.0 * uniform(key, n) - 1.0 if self.phase.needs_offset else None

    def _direct(self, scene, x, d, gid, key, n, active, o=None, h=None):
        """Light scattered at event x towards the viewer (the ray came along d from o):
        phase(light -> -d) * L_light * T_noise * visibility (* sheet factor), one sample."""
        it = dr.zeros(mi.Interaction3f)
        it.p = x
        u = mi.Point2f(uniform(key, n), uniform(key, n + 1))
        ds, w_em = scene.sample_emitter_direction(it, u, False, active)
        ok = active & (ds.pdf > 0)
        # an infinite emitter's ds.dist is the diameter of the scene's shapes (0 without any)
        far = mi.has_flag(ds.emitter.flags(), mi.EmitterFlags.Infinite)
        dist = dr.select(far, dr.inf, ds.dist)
        shadow = mi.Ray3f(x, ds.d, dist * (1 - 1e-4), mi.Float(0.0), it.wavelengths)
        vis = ~scene.ray_test(shadow, ok) if self._has_shapes(scene) else mi.Bool(True)
        A, fault = self.tracer.depth(x, ds.d, dist, ok, self._skip(gid, ok), checked=True)
        T = dr.exp(-A)
        if o is not None:
            T *= self._sheet_factor(gid, o, d, x, ds.d, ok)
        # light travels along -ds.d into the event and leaves along -d (towards the viewer)
        ph = self.phase.eval(-ds.d, -d, self._axis(gid, ok), h)
        return dr.select(ok & vis, w_em * T * ph, 0.0), fault

    @staticmethod
    def _has_shapes(scene):
        return len(scene.shapes()) > 0

    def sample(self, scene, sampler, ray, medium=None, active=True):
        lights = self._lights(scene)
        scatter = bool(lights) and max(self.albedo) > 0 and self.max_depth >= 2
        emission = self.emission if self.emission >= 0 else (0.0 if lights else 1.0)
        if self.empty or (not scatter and emission == 1.0):
            return super().sample(scene, sampler, ray, medium, active)   # the EA kernel
        active = mi.Bool(active)
        Lb, tmax = self.background_radiance(scene, ray, active)
        key = lane_key(sampler, active)
        if not self.tracer.grid.paged:
            L, _ = self._radiance(scene, ray.o, ray.d, tmax, Lb, key, active, scatter,
                                  emission)
            return dr.select(active, L, 0.0), active, []
        from . import pager      # regions generated on demand
        o, d = mi.Point3f(ray.o), mi.Vector3f(ray.d)
        n = dr.width(o)
        act = dr.full(mi.Bool, True, n) & active
        tmax, Lb = mi.Float(tmax) + dr.zeros(mi.Float, n), mi.Color3f(Lb)
        dr.eval(o, d, tmax, Lb, key, act)

        def run(idx):
            oo, dd, tm, lb, kk, aa = pager.gather_lanes(idx, o, d, tmax, Lb, key, act)
            L, fault = self._radiance(scene, oo, dd, tm, lb, kk, aa, scatter, emission)
            return (L,), fault
        L, = pager.run_lanes([self.tracer.grid.pool], n, run)
        return dr.select(act, L, 0.0), active, []

    def _radiance(self, scene, o, d, tmax, Lb, key, active, scatter, emission):
        """(radiance along rays o + t d ending at tmax on Lb, the lanes whose walks met a
        region not resident)."""
        albedo = self.d_albedo
        A, ev, t, col, gid, fault = self.tracer.first_event(o, d, tmax, key, active,
                                                            checked=True)
        w = one_minus_exp(A)
        L = dr.exp(-A) * Lb + dr.select(ev, w * emission * col, 0.0)
        if scatter:
            x = o + t * d
            beta = dr.select(ev, w * albedo * col, 0.0)
            h = self._offset(key, streams.LIT_OFFSET)
            Ld, f = self._direct(scene, x, d, gid, key, streams.LIGHT, ev & ~fault, o, h)
            L, fault = L + beta * Ld, fault | f
            if self.max_depth > 2:
                L, f = self._bounces(scene, x, mi.Vector3f(d), gid, beta, L, key, ev & ~fault,
                                     albedo, emission, h)
                fault |= f
        return L, fault

    def _bounces(self, scene, x, d, gid, beta, L, key, active, albedo, emission, h=None):
        """Multiple scattering: events 2 .. max_depth - 1 (phase sampled exactly; a hair
        event's offset h is carried from its light sample to its scattered direction)."""
        tr = self.tracer
        h = mi.Float(0.0) if h is None else h

        def body(depth, x, d, gid, beta, L, act, h, fault):
            k = streams.vertex_key(key, depth)
            t_axis = self._axis(gid, act)
            n = streams.PHASE
            wo, wgt, _ = self.phase.sample(d, uniform(k, n), uniform(k, n + 1), t_axis,
                                           uniform(k, n + 2), uniform(k, n + 3), h)
            beta = beta * wgt
            A, ev, t, col, g2, f = tr.first_event(x, wo, mi.Float(dr.inf), k, act,
                                                  self._skip(gid, act), checked=True)
            fault |= f
            ev &= act & ~f
            w = one_minus_exp(A)
            L += dr.select(ev, beta * w * emission * col, 0.0)
            beta = dr.select(ev, beta * w * albedo * col, 0.0)
            x_prev = x
            x = dr.select(ev, x + t * wo, x)
            h2 = self._offset(k, streams.LIT_OFFSET)
            Ld, f = self._direct(scene, x, wo, g2, k, streams.LIGHT, ev, x_prev, h2)
            L += beta * Ld
            fault |= f
            act = ev & (dr.max(beta) > 0) & (depth + 1 < self.max_depth - 1) & ~f
            return depth + 1, x, wo, g2, beta, L, act, (h if h2 is None else h2), fault
        state = dr.while_loop((mi.UInt32(1), x, d, gid, beta, L, mi.Bool(active), h,
                               mi.Bool(False)), lambda depth, x, d, gid, beta, L, act, *_: act,
                              body, label="bounces")
        return state[5], state[8]

    def to_string(self):
        return (f"ShellNoiseLit[albedo={self.albedo}, phase={self.phase.kind}, "
                f"max_depth={self.max_depth}]")


def lit_props(scene) -> dict:
    """``shellnoise_lit`` properties from a scene's [material] and [render] tables."""
    m = scene.material
    ph = Phase.from_scene(m.phase)
    return {"albedo": mi.ScalarColor3f([float(v) for v in m.albedo]), **ph.props(),
            "max_depth": int(scene.render.get("max_depth", 2))}


def scene_lights(scene, shift=(0.0, 0.0, 0.0)) -> dict:
    """Mitsuba emitters of a scene's [[light]] tables (positions shifted like the camera)."""
    out = {}
    for i, L in enumerate(scene.lights):
        e = {"type": "rgb", "value": [float(v) for v in L.irradiance]}
        if L.type == "directional":
            out[f"light{i}"] = {"type": "directional", "direction": [float(v) for v in
                                                                     L.direction],
                                "irradiance": e}
        else:
            p = np.asarray(L.position, float) - np.asarray(shift, float)
            out[f"light{i}"] = {"type": "point", "position": p.tolist(), "intensity": e}
    return out


def register():
    mi.register_integrator("shellnoise_lit", lambda props: ShellNoiseLit(props))
