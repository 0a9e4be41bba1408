"""Phase functions of the lit integrator, in Dr.Jit (traced; ``cuda_ad_rgb`` runs the same).

Directions follow the propagation convention: ``d`` is the direction the light travelled
before the event, ``w`` the direction after it; each function returns values per steradian.

* isotropic: 1 / (4 pi).
* Henyey-Greenstein (g): (1 - g^2) / (4 pi (1 + g^2 - 2 g cos)^1.5), cos = d . w; sampled
  exactly by inversion.
* fibre (beta): a fibre scatters onto the cone around its tangent t that keeps the
  longitudinal component (Kajiya-Kay / Marschner's R lobe without the shift): x = w . t is a
  normal of mean d . t and width ``beta`` reflected at -1 and 1 (the heat kernel of [-1, 1]
  with reflecting ends), the azimuth about t uniform; since d(omega) = dx dphi,
  p = f(x) / (2 pi). The reflected kernel is symmetric in (d . t, w . t) and integrates to 1
  over either, so the phase is reciprocal and a white furnace stays white; sampled exactly
  (a normal folded into [-1, 1]); evaluated with the images within 4 of the interval (the
  next ones weigh below exp(-8 / beta^2)). ``t`` is each Gaussian's long axis
  (``gaussian.long_axis``), so fur and grass blades scatter along their length.
* hair (``model.fibre.HairParams``: eumelanin, pheomelanin, longitudinal / azimuthal
  roughness, scale tilt, eta): the R, TT, TRT lobes of Chiang et al. 2016 about the strand
  axis t (``fibre.HairLobes``, the twin of ``model.fibre``, whose docstring states the model and
  its normalisation): p(d -> w) = S(wi = w, wo = -d), Mitsuba ``hair``'s eval(wi, wo) with wi
  towards the viewer. It needs the event's offset ``h`` in [-1, 1] across the strand, drawn
  uniformly once per event and used for both the light it receives (``eval``) and the
  direction it scatters to (``sample``): averaged over h it is the far-field fibre phase.
  ``eval`` returns the rgb value S = a p (the fibre's pigment absorption a <= 1 times a
  normalised phase; a = 1 without pigment): its integral over the incoming direction d is a.

API, every kind. ``eval(d, w, t, h)``: the value per steradian (Float, Color3f for hair).
``sample(d, u1, u2, t, u3, u4, h) -> (w, weight, pdf)`` is for paths traced from the camera:
the path travels along ``d`` (so light leaves the event along -d) and continues along ``w``
(light arrives along -w); ``weight = eval(-w, -d, t, h) / pdf``, the adjoint value over the
density of w, and ``pdf(d, w, t, h)`` is that density (for MIS against light sampling).
Isotropic and hg are reciprocal and sampled exactly: weight 1. The fibre kind samples
eval(d, .) exactly: weight eval(-w, -d) / eval(d, w). Hair samples wo given wi = -d exactly
(Chiang's lobes, ``model.fibre.sample``): weight S / pdf. ``dims`` uniforms are used (2, hair
4); ``needs_axis`` / ``needs_offset`` say whether t / h must be supplied.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..model.fibre import KEYS as HAIR_KEYS, MELANIN_KEYS, HairParams
from .fibre import HairLobes

INV_4PI = float(1.0 / (4.0 * np.pi))
INV_2PI = float(1.0 / (2.0 * np.pi))
SQRT2 = float(np.sqrt(2.0))


KINDS = ("isotropic", "hg", "fibre", "hair")


class Phase:
    """``kind`` in {'isotropic', 'hg', 'fibre', 'hair'}; ``g`` (hg), ``beta`` (fibre) or
    ``hair`` (a ``model.fibre.HairParams``)."""

    def __init__(self, kind: str = "isotropic", g: float = 0.0, beta: float = 0.3,
                 hair: HairParams | None = None):
        if kind not in KINDS:
            raise ValueError(f"phase: expected isotropic, hg, fibre or hair, got {kind!r}")
        self.kind, self.g, self.beta = kind, float(g), float(beta)
        if self.kind == "hg" and abs(self.g) < 1e-4:
            self.kind = "isotropic"
        self.hair = (hair or HairParams()) if kind == "hair" else None
        self.lobes = HairLobes(self.hair) if kind == "hair" else None
        # what the kernels read: opaque device scalars (an edit recompiles nothing)
        self.d_g = dr.opaque(mi.Float, self.g)
        self.d_beta = dr.opaque(mi.Float, self.beta)
        self._hair_values = None

    @staticmethod
    def from_scene(spec) -> "Phase":
        if isinstance(spec, dict):
            kind = spec.get("type", "isotropic")
            return Phase(kind, spec.get("g", 0.0), spec.get("beta", spec.get("width", 0.3)),
                         HairParams.from_dict({k: v for k, v in spec.items() if k != "type"})
                         if kind == "hair" else None)
        return Phase(str(spec))

    @staticmethod
    def from_props(props) -> "Phase":
        """From Mitsuba plugin properties: ``phase``, ``g``, ``beta`` and the ``HAIR_KEYS``
        (or ``melanin``, ``redness``) for ``phase = 'hair'``."""
        kind = str(props.get("phase", "isotropic"))
        hair = None
        if kind == "hair":
            hair = HairParams.from_dict({k: props.get(k) for k in HAIR_KEYS + MELANIN_KEYS
                                         if k in props})
        return Phase(kind, float(props.get("g", 0.0)), float(props.get("beta", 0.3)), hair)

    def props(self) -> dict:
        """The plugin properties that ``from_props`` reads back."""
        out = {"phase": self.kind, "g": self.g, "beta": self.beta}
        if self.hair is not None:
            out.update({k: float(getattr(self.hair, k)) for k in HAIR_KEYS})
        return out

    def params(self) -> dict:
        """The traversed parameters of this kind: name -> its device scalar."""
        if self.kind == "hg":
            return {"g": self.d_g}
        if self.kind == "fibre":
            return {"beta": self.d_beta}
        if self.kind == "hair":
            if self._hair_values is None:
                self._hair_values = {k: dr.opaque(mi.Float, float(getattr(self.hair, k)))
                                     for k in HAIR_KEYS}
            return dict(self._hair_values)
        return {}

    def parameters_changed(self, keys) -> None:
        """Read edited parameters back (host copies; hair: its derived constants); a value
        out of range is a ``ValueError`` naming it."""
        from .params import host
        if self.kind == "hg" and "g" in keys:
            self.g = host(self.d_g)[0]
            if not -1.0 < self.g < 1.0:
                raise ValueError(f"phase: g: expected a number in (-1, 1), got {self.g}")
        if self.kind == "fibre" and "beta" in keys:
            self.beta = host(self.d_beta)[0]
            if not 0.0 < self.beta < 1e3:
                raise ValueError(f"phase: beta: expected a number in (0, 1000), got {self.beta}")
        if self.kind == "hair" and self._hair_values and any(k in self._hair_values
                                                             for k in keys):
            self.set_hair(HairParams.from_dict({k: host(v)[0] for k, v in
                                                self._hair_values.items()}))

    def set_hair(self, hair: HairParams):
        """Change the fibre parameters without recompiling (opaque device scalars)."""
        self.hair = hair
        self.lobes.set(hair)

    @property
    def needs_axis(self) -> bool:
        return self.kind in ("fibre", "hair")

    @property
    def needs_offset(self) -> bool:
        return self.kind == "hair"

    @property
    def dims(self) -> int:
        return 4 if self.kind == "hair" else 2

    # -------------------------------------------------------------- traced
    def _fibre_density(self, mu, x):
        """Reflected normal on [-1, 1]: the images mu + 4n and 2 - mu + 4n, |n| <= 1."""
        inv = 1.0 / self.d_beta
        f = mi.Float(0.0)
        for c in (0.0, 4.0, -4.0):
            f += dr.exp(-0.5 * dr.square((x - mu - c) * inv))
            f += dr.exp(-0.5 * dr.square((x + mu - 2.0 - c) * inv))
        return f * (inv / float(np.sqrt(2 * np.pi)))

    def eval(self, d, w, t=None, h=None):
        """Value per steradian of scattering d -> w (Float; Color3f for hair)."""
        if self.kind == "hair":
            return self.lobes.eval(w, -d, t, h)
        if self.kind == "isotropic":
            return mi.Float(INV_4PI)
        if self.kind == "hg":
            g = self.d_g
            den = 1.0 + g * g - 2.0 * g * dr.dot(d, w)
            return (1.0 - g * g) * INV_4PI * dr.rsqrt(den * den * den)
        return self._fibre_density(dr.dot(d, t), dr.dot(w, t)) * INV_2PI

    def pdf(self, d, w, t=None, h=None):
        """Density per steradian that ``sample(d, ...)`` returns w."""
        if self.kind == "hair":
            return self.lobes.pdf(-d, w, t, h)
        return self.eval(d, w, t)

    def sample(self, d, u1, u2, t=None, u3=None, u4=None, h=None):
        """(w, weight = eval(-w, -d) / pdf, pdf) for a path travelling along d (module doc)."""
        if self.kind == "hair":
            return self.lobes.sample(-d, t, h, u1, u2, u3, u4)
        w = self._sample_dir(d, u1, u2, t)
        pdf = self.eval(d, w, t)
        if self.kind == "fibre":
            adj = self.eval(-w, -d, t)
            return w, dr.select(pdf > 0, adj / dr.select(pdf > 0, pdf, 1.0), 0.0), pdf
        return w, mi.Float(1.0), pdf

    def _sample_dir(self, d, u1, u2, t):
        if self.kind == "isotropic":
            return mi.warp.square_to_uniform_sphere(mi.Point2f(u1, u2))
        if self.kind == "hg":
            g = self.d_g
            tiny = dr.abs(g) < 1e-4          # an edited g near 0: isotropic, no 0 / 0
            g = dr.select(tiny, 1e-4, g)
            sq = (1.0 - g * g) / (1.0 - g + 2.0 * g * u1)
            cos = dr.select(tiny, 1.0 - 2.0 * u1,
                            dr.clip((1.0 + g * g - sq * sq) / (2.0 * g), -1.0, 1.0))
            frame = mi.Frame3f(d)
        else:
            y = dr.dot(d, t) + self.d_beta * SQRT2 * dr.erfinv(dr.clip(2.0 * u1 - 1.0, -1.0, 1.0))
            z = y + 1.0 - 4.0 * dr.floor((y + 1.0) * 0.25)          # (y + 1) mod 4
            cos = dr.clip(dr.select(z <= 2.0, z - 1.0, 3.0 - z), -1.0, 1.0)
            frame = mi.Frame3f(t)
        sin = dr.safe_sqrt(1.0 - cos * cos)
        phi = 2.0 * np.pi * u2
        sp, cp = dr.sincos(phi)
        return frame.to_world(mi.Vector3f(sin * cp, sin * sp, cos))
