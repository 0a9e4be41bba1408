"""The ``shellnoise_ea`` integrator: exact emission-absorption ground truth (paper Eq. 5-6).

.. pluginparameters::

 * - filename
   - |string|
   - A scene TOML (its noise is generated with the numpy model) or an .npz of world Gaussians
     (means, covariances, masses, colours). Or call ``set_gaussians(GaussianSet)`` after
     loading. (Default: none)
 * - background
   - |rgb|
   - Radiance behind the noise where a ray leaves the scene without hitting an emitter.
     (Default: 0)
 * - cell_factor
   - |float|
   - Candidate-grid cell side in units of the median Gaussian bounding-box side. (Default: 0.6)
 * - events
   - |int|
   - Independent events drawn per camera ray in the same walk (colour noise / events), 1 to
     64 (``streams.MAX_EVENTS``). (Default: 1)

Unbiased, with exact transmittance (no Monte Carlo variance in T), flat kernels and grazing
rays included; see ``tracer`` for the estimator. Scene surfaces end rays (their emitters
count); environment emitters are seen through the noise. No scattering: lights other than
emitters seen directly are ignored (``shellnoise_lit`` adds them).

.. code-block:: python

    mi.set_variant('llvm_ad_rgb'); import mi_shellnoise.mitsuba
    integ = mi.load_dict({'type': 'shellnoise_ea', 'filename': 'grass.toml'})

.. code-block:: xml

    <integrator type="shellnoise_ea"><string name="filename" value="grass.toml"/></integrator>
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .data import build_tracer, load_gaussians
from .grid import DEFAULT_CELL_FACTOR, spatial_order
from .params import DIFF, check_grad, host, opaque
from .streams import MAX_EVENTS
from .tracer import EVENTS, lane_key


def _rgb(props, name, default=0.0):
    if name not in props:
        return [default] * 3
    v = props.get(name)
    try:
        return [float(v[i]) for i in range(3)]
    except TypeError:
        return [float(v)] * 3


class ShellNoiseEA(mi.SamplingIntegrator):
    def __init__(self, props=mi.Properties()):
        super().__init__(props)
        self.set_background(_rgb(props, "background"))
        self.cell_factor = float(props.get("cell_factor", DEFAULT_CELL_FACTOR))
        self.events = int(props.get("events", EVENTS))
        if not 1 <= self.events <= MAX_EVENTS:
            raise ValueError(f"shellnoise_ea: events: expected 1 to {MAX_EVENTS}, got "
                             f"{self.events}")
        self.tracer = None
        self.empty = False
        path = props.get("filename", "")
        if path:
            self.set_gaussians(load_gaussians(str(path)))

    def set_background(self, rgb):
        """The backdrop radiance: 3 floats, or a device Color3f used as it is (shared)."""
        self.d_background = rgb if isinstance(rgb, mi.Color3f) else opaque(mi.Color3f(rgb))
        self.background = host(self.d_background)[:3]

    def traverse(self, cb):
        cb.put("background", self.d_background, DIFF)

    def parameters_changed(self, keys=[]):
        check_grad("shellnoise_ea", "background", self.d_background)
        self.set_background(opaque(self.d_background))

    def set_gaussians(self, gs, cell_factor=None):
        """Use these world Gaussians (a ``model.gaussian.GaussianSet``)."""
        self.empty = len(gs) == 0      # e.g. density 0 everywhere: the image is the background
        self.tracer = None if self.empty else \
            build_tracer(spatial_order(gs), self.cell_factor if cell_factor is None else
                         cell_factor)
        return self

    def set_source(self, source, budget: int | None = None, cell_factor=None):
        """Render-time generation: trace the regions of ``source`` (``mi_shellnoise.regions``)
        generated when a walk first reaches them, in a pool of at most ``budget`` bytes
        (default: the memory budget)."""
        from .. import resources
        from .pool import paged_tracer
        budget = resources.budget()[0] if budget is None else budget
        cf = self.cell_factor if cell_factor is None else cell_factor
        phase = getattr(self, "phase", None)
        self.tracer = paged_tracer(source, budget, cf,
                                   with_axis=bool(phase is not None and phase.needs_axis))
        self.empty = len(self.tracer.grid.pool.occupied) == 0
        self.sheet = None
        return self

    def background_radiance(self, scene, ray, active):
        """(radiance at the ray's end, tmax): a surface's emission, or environment + background."""
        si = scene.ray_intersect(mi.Ray3f(ray), active)
        em = si.emitter(scene, active)
        Le = em.eval(si, active) if scene.emitters() else mi.Color3f(0.0)  # null: zero
        Le = dr.select(si.is_valid(), Le, Le + self.d_background)
        return Le, dr.select(si.is_valid(), si.t, dr.inf)

    def sample(self, scene, sampler, ray, medium=None, active=True):
        if self.empty:
            Lb, _ = self.background_radiance(scene, ray, active)
            return dr.select(active, Lb, 0.0), mi.Bool(active), []
        if self.tracer is None:
            raise RuntimeError("shellnoise_ea: no Gaussians (give 'filename' or call "
                               "set_gaussians)")
        Lb, tmax = self.background_radiance(scene, ray, active)
        if self.tracer.grid.paged:
            L, T = self._paged(ray, tmax, sampler, active)
        else:
            L, T, _, _ = self.tracer.radiance(ray.o, ray.d, tmax, sampler, active, self.events)
        L = L + T * Lb
        return dr.select(active, L, 0.0), mi.Bool(active), []

    def _paged(self, ray, tmax, sampler, active):
        """``Tracer.radiance`` over regions generated on demand (``pager.run_lanes``):
        (emitted radiance, T) per lane."""
        from .pager import gather_lanes, run_lanes
        key = lane_key(sampler, active)
        o, d = mi.Point3f(ray.o), mi.Vector3f(ray.d)
        n = dr.width(o)
        act = dr.full(mi.Bool, True, n) & mi.Bool(active)
        tmax = mi.Float(tmax) + dr.zeros(mi.Float, n)
        dr.eval(o, d, tmax, key, act)

        def run(idx):
            oo, dd, tm, kk, aa = gather_lanes(idx, o, d, tmax, key, act)
            L, T, _, _, flt = self.tracer.radiance(oo, dd, tm, kk, aa, self.events,
                                                   checked=True)
            return (L, T), flt
        return run_lanes([self.tracer.grid.pool], n, run)

    def aov_names(self):
        return []

    def to_string(self):
        n = self.tracer.rec.count if self.tracer else 0
        return f"ShellNoiseEA[gaussians={n}]"


def register():
    mi.register_integrator("shellnoise_ea", lambda props: ShellNoiseEA(props))
