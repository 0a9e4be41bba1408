"""The ``shellnoise`` plugin: a shell noise as an object of a Mitsuba scene, and as a medium
for Mitsuba's own ``volpath`` / ``prbvolpath``.

.. pluginparameters::

 * - filename
   - |string|
   - A scene TOML (its noise is generated with the numpy model; its [material] albedo and
     phase are the defaults of the two properties below) or an .npz of world Gaussians
     (means, covariances, masses, colours). Or call ``set_gaussians(GaussianSet)``.
 * - to_world
   - |transform|
   - Places the noise in the scene (applied to the Gaussians in float64 on the host: means
     mapped, covariances L Sigma L^T, masses times |det L|, so a scaled noise is the same
     material over a larger volume). (Default: identity)
 * - albedo
   - |rgb|
   - Scattering albedo; an event caused by Gaussian i scatters albedo * c_i (the kernel's
     colour multiplies the albedo: it is the pigment). (Default: 0.8)
 * - density_scale
   - |float|
   - Multiplies every Gaussian's extinction. (Default: 1)
 * - tint
   - |rgb|
   - Multiplies every kernel colour c_i. (Default: 1)
 * - phase, g, beta, eumelanin, pheomelanin, ...
   - |string|, |float|
   - Phase function for ``shellnoise_path`` (``phase.Phase``): ``isotropic``, ``hg``
     (asymmetry ``g``), ``fibre`` (cone around each Gaussian's long axis, width ``beta``) or
     ``hair`` (Chiang's fibre lobes, Mitsuba ``hair``'s parameter names). A nested Mitsuba
     phase plugin (``isotropic`` or ``hg``) may be given instead; ``volpath`` always uses the
     nested one (``hg`` given as a string is nested for it). (Default: isotropic)
 * - emission
   - |float|
   - Scale of the emission-absorption term c_i (paper Eq. 5) in ``shellnoise_path``.
     (Default: 1 when the scene has no emitters, else 0)
 * - cell_factor
   - |float|
   - Candidate-grid cell side in units of the median Gaussian box side. (Default: 0.6)
 * - lookup
   - |string|
   - For ``volpath`` only: ``grid`` (default): n_a from the candidate grid of the Gaussians
     (``Tracer.noise_at``); ``impulses``: from the procedural definition of a scene TOML, the
     impulses of the 27 neighbour cells generated at every lookup (``impulses.DeviceShell``,
     the Dr.Jit twin of the model's impulses): about 10x less device memory, and one to two
     orders of magnitude slower per lookup (docs/REFERENCE.md). Or ``set_noise``.
     ``shellnoise_path`` needs the grid (closed forms along rays).

**As a scene object** (the way to put fur and grass in one's own scene). Mitsuba 3.9 lets
Python register no volume and no custom-intersection shape that works on the LLVM backend,
but a scene accepts any plugin object as a child and ``mi.traverse`` visits it. So the noise
is a top-level child of the scene, next to the shapes and emitters; the ``shellnoise_path``
integrator finds every ``shellnoise`` child by traversing the scene and traces it exactly
(closed-form free flights and transmittance, sheets included) together with the scene's
surfaces, BSDFs and emitters. Mitsuba's own integrators ignore a top-level medium. Several
noises (fur on a character and grass on its ground) are several children.

``mi.traverse(scene)`` exposes ``NAME.density_scale``, ``NAME.albedo``, ``NAME.tint`` and the
phase's parameters (``NAME.g``, ``NAME.beta``, or the hair's ``NAME.eumelanin``, ...); editing them
and calling ``params.update()`` changes the next render without rebuilding the noise (the
records' prefactors and colours are rescaled on the device; the candidate grid is kept) and
without recompiling (the values are opaque device arrays, ``params``). ``albedo`` and ``tint``
are differentiable; ``density_scale`` and the phase's parameters are not, and refuse gradient
tracking in one line (``params.NotDifferentiableError``; docs/REFERENCE.md lists them).

.. code-block:: python

    scene = mi.load_dict({
        'type': 'scene',
        'integrator': {'type': 'shellnoise_path', 'max_depth': 8},
        'sensor': {...},
        'body': {'type': 'ply', 'filename': 'bunny.ply', 'bsdf': {'type': 'diffuse'}},
        'fur': {'type': 'shellnoise', 'filename': 'fur_bunny.toml',
                'to_world': mi.ScalarTransform4f().translate([0, 0, 1]),
                'albedo': [0.9, 0.9, 0.9], 'phase': 'hg', 'g': 0.3},
        'sun': {'type': 'directional', 'direction': [0, -1, 0]},
        'sky': {'type': 'constant', 'radiance': 0.3},
    })
    img = mi.render(scene, spp=64)
    params = mi.traverse(scene); params['fur.density_scale'] = 0.5; params.update()

.. code-block:: xml

    <scene version="3.0.0">
        <integrator type="shellnoise_path"><integer name="max_depth" value="8"/></integrator>
        <medium type="shellnoise" id="fur">
            <string name="filename" value="fur_bunny.toml"/>
            <transform name="to_world"><translate z="1"/></transform>
            <rgb name="albedo" value="0.9"/>
            <phase type="hg"><float name="g" value="0.3"/></phase>
        </medium>
        ...
    </scene>

**As a medium** (``volpath``): give it as the ``interior`` of a null-BSDF shape that bounds
it (``render.medium_box``). sigma_t(x) = density_scale n_a(x) (paper Eq. 2) from the candidate
grid (``Tracer.noise_at``), sigma_s = albedo * n_rgb * sigma_t; the majorant is one global
constant (a 3.9 Python medium cannot supply more: ``sample_interaction`` is fixed C++ code),
the exact bound max over cells of the sum of the candidates' peaks. Media have no emission
in Mitsuba. A sheet (sz = 0) is a distribution with no point density: ``volpath`` cannot see
it (``check_volumetric`` raises ``FlatKernelError`` where the project builds such a render).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .errors import FlatKernelError
from .data import load_gaussians
from .ea_integrator import _rgb
from .gaussian import GaussianRecords
from .grid import DEFAULT_CELL_FACTOR, CandidateGrid, spatial_order
from .params import DIFF, NONDIFF, check_grad, opaque, refuse_grad
from .phase import Phase
from .tracer import Tracer

# the traversed parameters with a derivative (tests/test_mitsuba_traverse.py checks each
# against finite differences); the others refuse gradient tracking, saying why
DIFFERENTIABLE = ("albedo", "tint")
NOT_DIFFERENTIABLE = {
    "density_scale": "it scales the extinction every exact walk reads through gathers inside "
                     "Dr.Jit symbolic loops, which have no reverse-mode derivative",
    "tint": "it scales the kernel colours that the walks gather inside symbolic loops",
}


def check_volumetric(gs):
    n = int(np.count_nonzero(gs.flat))
    if n:
        raise FlatKernelError(
            f"the shellnoise medium cannot hold flat kernels: {n} of {len(gs)} Gaussians are "
            "sheets (a scale of 0), whose extinction is a distribution with no point value; "
            "render this scene with the shellnoise_ea or shellnoise_lit integrator, or give "
            "the kernel a non-zero thickness")


def majorant_bound(tracer) -> float:
    """max over grid cells of the sum of the listed Gaussians' peak densities (exact bound)."""
    g = tracer.grid
    sz = np.array(tracer.rec.sz)
    peak = np.array(tracer.rec.pref) / (np.sqrt(2 * np.pi) * np.where(sz > 0, sz, np.inf))
    items, off = np.array(g.items), np.array(g.offsets).astype(np.int64)
    if len(items) == 0:
        return 0.0
    cs = np.concatenate([[0.0], np.cumsum(peak[items], dtype=np.float64)])
    return float(np.max(cs[off[1:]] - cs[off[:-1]])) * (1 + 1e-5)


def _phase_of(props):
    """(Phase for shellnoise_path, nested Mitsuba phase dict to add for volpath or None)."""
    nested = [props[k] for k in props.keys() if isinstance(props[k], mi.PhaseFunction)]
    if nested:
        ph = nested[0]
        name = ph.class_name() if hasattr(ph, "class_name") else type(ph).__name__
        if "HG" in name:
            return Phase("hg", float(mi.traverse(ph)["g"][0]) if hasattr(
                mi.traverse(ph)["g"], "__len__") else float(mi.traverse(ph)["g"])), None
        if "Isotropic" in name:
            return Phase("isotropic"), None
        raise ValueError(f"shellnoise: nested phase {name}: shellnoise_path traces "
                         "isotropic or hg nested phases (or phase = 'fibre')")
    ph = Phase.from_props(props)
    return ph, ({"type": "hg", "g": ph.g} if ph.kind == "hg" else None)


def _scene_material(props):
    """A scene TOML given as ``filename``: (its Gaussians, props with its [material] albedo and
    phase as defaults); an .npz or none: (None or its Gaussians, props)."""
    path = str(props.get("filename", "")) if ("filename" in props) else ""
    if not path:
        return None
    if not path.lower().endswith(".toml"):
        return load_gaussians(path)
    from .. import scene as scene_mod
    sc = scene_mod.load(path)
    m = sc.material
    if "albedo" not in props and max(m.albedo) > 0:
        props["albedo"] = mi.ScalarColor3f([float(v) for v in m.albedo])
    nested = any(isinstance(props[k], mi.PhaseFunction) for k in props.keys())
    if not nested and "phase" not in props:
        for k, v in Phase.from_scene(m.phase).props().items():
            props[k] = v
    return sc.noise().gaussians()


class ShellNoiseMedium(mi.Medium):
    def __init__(self, props=mi.Properties()):
        lookup = props.get("lookup", "grid")
        if lookup not in ("grid", "impulses"):
            raise ValueError(f"shellnoise medium: lookup must be \"grid\" or \"impulses\", "
                             f"got {lookup!r}")
        sn = None
        if lookup == "impulses" and "filename" in props:
            from .. import scene as scene_mod
            sn = scene_mod.load(str(props.get("filename"))).noise()
            del props["filename"]
        gs = _scene_material(props)
        phase, nested = _phase_of(props)
        if nested is not None:
            props["_volpath_phase"] = mi.load_dict(nested)   # so volpath scatters alike
        super().__init__(props)
        self.m_is_homogeneous = False
        self.m_has_spectral_extinction = False
        self.phase = phase
        # look-dev parameters in device memory (opaque): an edit changes data, not kernels
        self.albedo = opaque(mi.Color3f(_rgb(props, "albedo", 0.8)))
        self.tint = opaque(mi.Color3f(_rgb(props, "tint", 1.0)))
        self.density_scale = opaque(mi.Float(float(props.get("density_scale", 1.0))))
        self.emission = float(props.get("emission", -1.0))
        self.cell_factor = float(props.get("cell_factor", DEFAULT_CELL_FACTOR))
        tw = props.get("to_world", None)
        self.to_world = None if tw is None else np.array(tw.matrix, np.float64)
        self.tracer = self.shell = None
        self.empty = True
        self.count = 0
        self._majorant = None
        if sn is not None:
            self.set_noise(sn)
        elif gs is not None:
            self.set_gaussians(gs)

    # ----------------------------------------------------------- data
    def set_gaussians(self, gs, cell_factor=None):
        """Use these world Gaussians (a ``model.gaussian.GaussianSet``; ``to_world`` applies)."""
        if self.to_world is not None and not np.allclose(self.to_world, np.eye(4)):
            gs = gs.transformed(self.to_world)
        gs = spatial_order(gs)
        self.gaussians = gs
        self.count = len(gs)
        self.empty = len(gs) == 0
        self.flat_count = int(np.count_nonzero(gs.flat))
        self._majorant = None
        if self.empty:
            self.tracer = None
            return self
        cf = self.cell_factor if cell_factor is None else cell_factor
        rec = GaussianRecords(gs, (0.0, 0.0, 0.0), with_axis=self.phase.needs_axis)
        self.tracer = Tracer(rec, CandidateGrid(gs, (0.0, 0.0, 0.0), cell_factor=cf))
        self.sheet = mi.Bool(np.asarray(gs.flat))
        self._pref0, self._colour0 = mi.Float(rec.pref), mi.Float(rec.colour)
        g = self.tracer.grid
        lo = np.asarray(g.lo, float)
        self.bbox_lo, self.bbox_hi = lo.tolist(), (lo + g.res * g.cell).tolist()
        self._apply_look()
        return self

    def set_source(self, source, budget: int | None = None, cell_factor=None):
        """Render-time generation: trace the regions of ``source`` (a
        ``mi_shellnoise.regions`` source, in this scene's coordinates) generated when a
        walk of ``shellnoise_path`` first reaches them, into a pool of at most ``budget``
        bytes (default: the memory budget, ``resources.budget``). ``volpath`` has no such
        walks: it gets the explicit Gaussians when it first asks (``majorant``)."""
        from .. import resources
        from .pool import paged_tracer
        if budget is None:
            budget = resources.budget()[0]
        cf = self.cell_factor if cell_factor is None else cell_factor
        self.source = source
        self.tracer = paged_tracer(source, budget, cf, with_axis=self.phase.needs_axis)
        self.empty = len(self.tracer.grid.pool.occupied) == 0
        self.flat_count = 1 if source.has_sheets else 0
        self.count = 0
        self.sheet = None
        lat = self.tracer.grid.pool.lattice
        lo = np.asarray(lat.origin, float)
        self.bbox_lo, self.bbox_hi = lo.tolist(), (lo + lat.res * lat.cell).tolist()
        self._majorant = None
        self._apply_look()
        return self

    @property
    def paged(self) -> bool:
        """Regions generated at render time (``set_source``)."""
        return self.tracer is not None and self.tracer.grid.paged

    def set_noise(self, sn):
        """For volpath: evaluate n_a from the procedural ``ShellNoise`` ``sn``, generating the
        impulses of the 27 neighbour cells at each lookup (no density_scale / tint). The
        majorant and the bounds are those of the explicit Gaussians (a grid built once for
        them, then released)."""
        from .impulses import DeviceShell
        gs = sn.gaussians()
        check_volumetric(gs)
        self.set_gaussians(gs)
        self.majorant            # computed while the grid exists
        self.tracer, self.shell = None, DeviceShell(sn)
        return self

    def _apply_look(self):
        """density_scale and tint into the device records (no rebuild of the grid)."""
        if self.tracer is None:
            return
        rec = self.tracer.rec
        if self.paged:               # applied as the records are read
            rec.density_scale = dr.maximum(mi.Float(self.density_scale), 0.0)
            rec.tint = dr.maximum(mi.Color3f(self.tint), 0.0)
            self._majorant = None
            return
        rec.pref = self._pref0 * dr.maximum(self.density_scale, 0.0)
        n = self.count
        tint = dr.maximum(self.tint, 0.0)
        idx = dr.arange(mi.UInt32, n)
        c = dr.gather(mi.Color3f, self._colour0, idx) * tint
        col = dr.zeros(mi.Float, 3 * n)
        dr.scatter(col, c, idx)
        rec.colour = col
        dr.eval(rec.pref, rec.colour)
        self._majorant = None

    def check_volumetric(self):
        check_volumetric(self.gaussians)

    def _explicit_for_volpath(self):
        """A paged medium asked for point densities (``volpath``): the explicit Gaussians
        of its whole source (``volpath`` samples anywhere in one megakernel)."""
        gs = self.source.all_gaussians()
        look = (self.density_scale, self.tint)
        self.to_world, self.density_scale, self.tint = None, look[0], look[1]
        self.set_gaussians(gs)

    @property
    def majorant(self) -> float:
        if self.paged:
            self._explicit_for_volpath()
        if self._majorant is None:
            self._majorant = 0.0 if self.tracer is None else majorant_bound(self.tracer)
        if self.tracer is None and self.shell is None:
            return 0.0
        return self._majorant

    # ----------------------------------------------------------- look-dev parameters
    def traverse(self, cb):
        for name, value in self._look().items():
            cb.put(name, value, DIFF if name in DIFFERENTIABLE else NONDIFF)

    def _look(self) -> dict:
        """The traversed parameters: name -> the device value the kernels read."""
        out = {"density_scale": self.density_scale, "albedo": self.albedo, "tint": self.tint}
        out.update(self.phase.params())
        return out

    def parameters_changed(self, keys=[]):
        look = self._look()
        for k in keys or look:
            if k in look and k not in DIFFERENTIABLE:
                refuse_grad("shellnoise", k, look[k], NOT_DIFFERENTIABLE.get(k, "phase"))
            elif k in look:
                check_grad("shellnoise", k, look[k])
            if k in look:
                opaque(look[k])
        self.phase.parameters_changed(keys)
        if any(k in keys for k in ("density_scale", "tint")) or not keys:
            self._apply_look()

    # ----------------------------------------------------------- medium interface
    def get_majorant(self, mei, active=True):
        return mi.UnpolarizedSpectrum(self.majorant)

    def get_scattering_coefficients(self, mei, active=True):
        na, rgb = (self.shell or self.tracer).noise_at(mei.p, active)
        sigma_t = mi.UnpolarizedSpectrum(na)
        sigma_s = mi.UnpolarizedSpectrum(self.albedo * rgb * na)
        sigma_n = mi.UnpolarizedSpectrum(dr.maximum(self.majorant - na, 0.0))
        return sigma_s, sigma_n, sigma_t

    def intersect_aabb(self, ray):
        box = mi.BoundingBox3f(mi.Point3f(self.bbox_lo), mi.Point3f(self.bbox_hi))
        hit, mint, maxt = box.ray_intersect(ray)
        return hit, mint, maxt

    def to_string(self):
        src = f"cells={self.shell.C}" if self.shell else f"gaussians={self.count}"
        return (f"ShellNoise[{src}, phase={self.phase.kind}, "
                f"albedo={self.albedo}, density_scale={self.density_scale}]")


def phase_dict(spec) -> dict | None:
    """The Mitsuba phase plugin of a scene's [material].phase, or None (no equivalent)."""
    ph = Phase.from_scene(spec)
    if ph.kind == "isotropic":
        return {"type": "isotropic"}
    if ph.kind == "hg":
        return {"type": "hg", "g": ph.g}
    return None


def medium_scene(gs, background, scene, shift=(0.0, 0.0, 0.0), noise_only=False):
    """(scene-dict entries, integrator dict, backdrop entries or None) of a volpath render of
    a scene file: the medium inside a null-BSDF box over the kernels' bounds with the scene's
    [material] albedo and phase, the scene's lights (positions shifted like the camera). The
    backdrop (render.background: seen by camera rays through the noise, lighting nothing) has
    no volpath equivalent: the third entries are a second scene, the same medium absorbing
    only under a constant environment of the backdrop, whose max_depth-1 volpath image is
    T * background (delta tracking: unbiased), added to the first. With the shot (not
    ``noise_only``): the body, objects and environment too."""
    from .render import medium_box
    from .shot import shot_entries
    check_volumetric(gs)
    ph = phase_dict(scene.material.phase)
    if ph is None:
        raise FlatKernelError(f"phase {scene.material.phase!r} has no Mitsuba phase plugin "
                              "(volpath takes isotropic or hg)")
    alb = scene.material.albedo if max(scene.material.albedo) > 0 else (0.8, 0.8, 0.8)
    med = mi.load_dict({"type": "shellnoise", "albedo": mi.ScalarColor3f(
        [float(v) for v in alb]), "phase": ph})
    med.set_gaussians(gs)
    extra = shot_entries(scene, shift, surfaces=not noise_only, environment=not noise_only,
                         lights=True)
    extra["noise"] = medium_box(med, med.bbox_lo, med.bbox_hi)
    backdrop = None
    if any(float(v) > 0 for v in background):
        dark = mi.load_dict({"type": "shellnoise", "albedo": mi.ScalarColor3f(0.0, 0.0, 0.0)})
        dark.set_gaussians(gs)
        backdrop = {"noise": medium_box(dark, dark.bbox_lo, dark.bbox_hi),
                    "backdrop": {"type": "constant", "radiance": {
                        "type": "rgb", "value": [float(v) for v in background]}}}
    return extra, {"type": "volpath", "max_depth": int(scene.render.get("max_depth", -1))}, \
        backdrop


def register():
    mi.register_medium("shellnoise", lambda props: ShellNoiseMedium(props))
