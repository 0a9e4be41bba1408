"""Phase functions of the lit integrator, in Dr.Jit (traced; ``cuda_ad_rgb`` runs the same).

Directions follow the propagation convention: ``d`` is the direction the light travelled
before the event, ``w`` the direction after it; each function returns values per steradian.

* isotropic: 1 / (4 pi).
* Henyey-Greenstein (g): (1 - g^2) / (4 pi (1 + g^2 - 2 g cos)^1.5), cos = d . w; sampled
  exactly by inversion.
* fibre (beta): a fibre scatters onto the cone around its tangent t that keeps the
  longitudinal component (Kajiya-Kay / Marschner's R lobe without the shift): x = w . t is a
  normal of mean d . t and width ``beta`` truncated to [-1, 1], the azimuth about t uniform;
  since d(omega) = dx dphi, p = f(x) / (2 pi), normalized and sampled exactly (erf / erf^-1).
  Not reciprocal where the truncation matters (|d . t| near 1); ``t`` is each Gaussian's long
  axis (``gaussian.long_axis``), so fur and grass blades scatter along their length.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

INV_4PI = float(1.0 / (4.0 * np.pi))
INV_2PI = float(1.0 / (2.0 * np.pi))
SQRT2 = float(np.sqrt(2.0))


class Phase:
    """``kind`` in {'isotropic', 'hg', 'fibre'}; ``g`` (hg) or ``beta`` (fibre)."""

    def __init__(self, kind: str = "isotropic", g: float = 0.0, beta: float = 0.3):
        if kind not in ("isotropic", "hg", "fibre"):
            raise ValueError(f"phase: expected isotropic, hg or fibre, got {kind!r}")
        self.kind, self.g, self.beta = kind, float(g), float(beta)
        if self.kind == "hg" and abs(self.g) < 1e-4:
            self.kind = "isotropic"

    @staticmethod
    def from_scene(spec) -> "Phase":
        if isinstance(spec, dict):
            return Phase(spec.get("type", "isotropic"), spec.get("g", 0.0),
                         spec.get("beta", spec.get("width", 0.3)))
        return Phase(str(spec))

    @property
    def needs_axis(self) -> bool:
        return self.kind == "fibre"

    # -------------------------------------------------------------- traced
    def _fibre_terms(self, d, t):
        mu = dr.dot(d, t)
        s = self.beta * SQRT2
        ea, eb = dr.erf((-1.0 - mu) / s), dr.erf((1.0 - mu) / s)
        return mu, s, ea, eb

    def eval(self, d, w, t=None):
        if self.kind == "isotropic":
            return mi.Float(INV_4PI)
        if self.kind == "hg":
            g = self.g
            den = 1.0 + g * g - 2.0 * g * dr.dot(d, w)
            return (1.0 - g * g) * INV_4PI * dr.rsqrt(den * den * den)
        mu, s, ea, eb = self._fibre_terms(d, t)
        x = dr.dot(w, t)
        f = dr.exp(-dr.square((x - mu) / s)) / (self.beta * float(np.sqrt(2 * np.pi))
                                                * dr.maximum(0.5 * (eb - ea), 1e-12))
        return f * INV_2PI

    def sample(self, d, u1, u2, t=None):
        """(w, weight = p(w) / pdf(w) = 1): exact importance sampling."""
        if self.kind == "isotropic":
            return mi.warp.square_to_uniform_sphere(mi.Point2f(u1, u2))
        if self.kind == "hg":
            g = self.g
            sq = (1.0 - g * g) / (1.0 - g + 2.0 * g * u1)
            cos = dr.clip((1.0 + g * g - sq * sq) / (2.0 * g), -1.0, 1.0)
            frame = mi.Frame3f(d)
        else:
            mu, s, ea, eb = self._fibre_terms(d, t)
            cos = dr.clip(mu + s * dr.erfinv(dr.clip(ea + u1 * (eb - ea), -1.0, 1.0)), -1.0, 1.0)
            frame = mi.Frame3f(t)
        sin = dr.safe_sqrt(1.0 - cos * cos)
        phi = 2.0 * np.pi * u2
        sp, cp = dr.sincos(phi)
        return frame.to_world(mi.Vector3f(sin * cp, sin * sp, cos))
