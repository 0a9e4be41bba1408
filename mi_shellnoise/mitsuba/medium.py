"""The ``shellnoise`` medium: the noise as a participating medium for Mitsuba's own
``volpath`` / ``prbvolpath`` (volumetric kernels only).

.. pluginparameters::

 * - filename
   - |string|
   - Scene TOML or .npz of world Gaussians (as ``shellnoise_ea``). Or ``set_gaussians``.
 * - albedo
   - |rgb|
   - Scattering albedo; sigma_s = albedo * n_rgb(x) * n_a(x). (Default: 0.8)
 * - lookup
   - |string|
   - ``grid`` (default): n_a from the candidate grid of the Gaussians (``Tracer.noise_at``);
     ``impulses``: from the procedural definition of a scene TOML, the impulses of the 27
     neighbour cells generated at every lookup (``impulses.DeviceShell``, the Dr.Jit twin of
     the model's impulses): about 10x less device memory, several times slower per lookup
     (``shellnoise bench reference --lookup-only``). Or ``set_noise``.
 * - (Nested plugin)
   - |phase|
   - Mitsuba phase function. (Default: isotropic)

sigma_t(x) = n_a(x) (paper Eq. 2) evaluated by the chosen lookup; the majorant is one global constant (a Mitsuba 3.9 Python medium cannot supply more: its
``sample_interaction`` and ``transmittance_eval_pdf`` are fixed C++ code), the exact bound
max over cells of the sum of the candidates' peak densities, so delta tracking stays
unbiased but pays null collisions where the shell is empty. Media have no emission in
Mitsuba: this renders the scattering model of ``shellnoise_lit``, not Eq. 5's emission.

A sheet (sz = 0) is a distribution, not a density: a medium cannot hold it, and giving one
raises ``ValueError`` naming the count (render sheets with ``shellnoise_ea`` /
``shellnoise_lit``, which treat them exactly).

.. code-block:: python

    'noise': {'type': 'shellnoise', 'filename': 'fur_bunny.toml',
              'albedo': mi.ScalarColor3f(0.8, 0.7, 0.6), 'phase': {'type': 'hg', 'g': 0.3}}
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from . import FlatKernelError
from .data import build_tracer, load_gaussians
from .ea_integrator import _rgb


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


class ShellNoiseMedium(mi.Medium):
    def __init__(self, props=mi.Properties()):
        super().__init__(props)
        self.m_is_homogeneous = False
        self.m_has_spectral_extinction = False
        self.albedo = _rgb(props, "albedo", 0.8)
        self.tracer = self.shell = None
        lookup = props.get("lookup", "grid")
        if lookup not in ("grid", "impulses"):
            raise ValueError(f"shellnoise medium: lookup must be \"grid\" or \"impulses\", "
                             f"got {lookup!r}")
        path = props.get("filename", "")
        if path and lookup == "impulses":
            from .. import scene as scene_mod
            self.set_noise(scene_mod.load(str(path)).noise())
        elif path:
            self.set_gaussians(load_gaussians(str(path)))

    def set_gaussians(self, gs, cell_factor=None):
        """Evaluate n_a from the candidate grid of the Gaussians ``gs``."""
        check_volumetric(gs)
        self.tracer, self.shell = build_tracer(gs, cell_factor), None
        self._bounds(self.tracer)
        return self

    def set_noise(self, sn):
        """Evaluate n_a from the procedural ``ShellNoise`` ``sn``, generating the impulses of
        the 27 neighbour cells at each lookup. The majorant and the bounds are those of the
        explicit Gaussians (a grid built once for them, then released)."""
        from .impulses import DeviceShell
        gs = sn.gaussians()
        check_volumetric(gs)
        self._bounds(build_tracer(gs))
        self.tracer, self.shell = None, DeviceShell(sn)
        return self

    def _bounds(self, tracer):
        self.majorant = majorant_bound(tracer)
        g = tracer.grid
        lo = np.asarray(g.lo, float)
        self.bbox_lo, self.bbox_hi = lo.tolist(), (lo + g.res * g.cell).tolist()

    def get_majorant(self, mei, active=True):
        return mi.UnpolarizedSpectrum(self.majorant)

    def get_scattering_coefficients(self, mei, active=True):
        na, rgb = (self.shell or self.tracer).noise_at(mei.p, active)
        sigma_t = mi.UnpolarizedSpectrum(na)
        sigma_s = mi.UnpolarizedSpectrum(mi.Color3f(self.albedo) * rgb * na)
        sigma_n = mi.UnpolarizedSpectrum(dr.maximum(self.majorant - na, 0.0))
        return sigma_s, sigma_n, sigma_t

    def intersect_aabb(self, ray):
        box = mi.BoundingBox3f(mi.Point3f(self.bbox_lo), mi.Point3f(self.bbox_hi))
        hit, mint, maxt = box.ray_intersect(ray)
        return hit, mint, maxt

    def to_string(self):
        n = self.tracer.rec.count if self.tracer else 0
        src = f"cells={self.shell.C}" if self.shell else f"gaussians={n}"
        return f"ShellNoiseMedium[{src}, majorant={getattr(self, 'majorant', 0):.4g}]"


def medium_scene(gs, background, scene):
    """(scene-dict entries, integrator dict) of a volpath render: the medium inside a
    null-BSDF box over the kernels' bounds, the scene's lights (no backdrop)."""
    from .lit_integrator import scene_lights
    from .render import medium_box
    check_volumetric(gs)
    med = mi.load_dict({"type": "shellnoise", "albedo": mi.ScalarColor3f(
        [float(v) for v in scene.material.albedo]) if max(scene.material.albedo) > 0
        else mi.ScalarColor3f(0.8, 0.8, 0.8)})
    med.set_gaussians(gs)
    extra = dict(scene_lights(scene))
    extra["noise"] = medium_box(med, med.bbox_lo, med.bbox_hi)
    return extra, {"type": "volpath", "max_depth": int(scene.render.get("max_depth", 2))}


def register():
    mi.register_medium("shellnoise", lambda props: ShellNoiseMedium(props))
