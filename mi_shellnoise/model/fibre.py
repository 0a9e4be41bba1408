"""Fibre scattering: the hair lobes of Chiang et al. 2016 as a phase function of a strand axis.

This module is the specification (numpy, float64). ``mitsuba/fibre.py`` is its Dr.Jit port and
is held to it on random directions (``tests/test_fibre.py``).

What is implemented. A scattering event on a strand of unit tangent ``t`` (root to tip), in the
BSDF convention of Mitsuba's ``hair``: ``wi`` points from the event towards the viewer (where
the scattered light goes, the camera side of a path), ``wo`` towards the light (where it comes
from). In a right-handed fibre frame (x, y, t),

    sin theta_i = wi . t,   sin theta_o = wo . t,   phi = atan2(. y, . x),   dphi = phi_o - phi_i,

and ``h`` in [-1, 1] the offset of the viewing ray across the strand's width (sin gamma_i = h).
The strand's scattering function, per steradian of ``wo``, is (Chiang et al. 2016, Eq. 1-2
and section 4, with d'Eon et al. 2011's longitudinal lobe; the terms of Mitsuba's ``hair`` BSDF
``eval(si.wi, wo)``, cosine included, and of pbrt-v3's ``HairBSDF`` times |cos|):

    S(wi, wo; h) = sum_{p=0}^{2} A_p(theta_i, h) M_p(theta_i^(p), theta_o) N_p(dphi; theta_i, h)
                   + A_3(theta_i, h) M_3(theta_i, theta_o) / (2 pi)

* p = 0 R (primary reflection), 1 TT (transmission), 2 TRT (secondary, coloured reflection),
  3 all longer paths (azimuthally uniform).
* Longitudinal ``M_p`` (d'Eon et al. 2011, Eq. 7): with v_p the lobe variance,
  M(theta_i, theta_o) = exp(-sin theta_i sin theta_o / v) I_0(cos theta_i cos theta_o / v)
  / (2 v sinh(1 / v)), a density in sin theta_o: int_{-1}^{1} M d(sin theta_o) = 1 exactly. The
  cuticle scales tilt each lobe's incident angle (Chiang Eq. 9-11): theta_i^(0) = theta_i - 2
  alpha (the R lobe's peak moves by 2 alpha along +t), theta_i^(1) = theta_i + alpha,
  theta_i^(2) = theta_i + 4 alpha, alpha = ``scale_tilt``.
* Variances from the longitudinal roughness beta_m (Chiang Eq. 7): v_0 = (0.726 beta_m +
  0.812 beta_m^2 + 3.7 beta_m^20)^2, v_1 = v_0 / 4, v_2 = v_3 = 4 v_0.
* Azimuthal ``N_p`` (Chiang Eq. 8, 12): a logistic of scale s = sqrt(pi / 8) (0.265 beta_n +
  1.194 beta_n^2 + 5.372 beta_n^22), trimmed to [-pi, pi] and renormalised, centred on
  Phi_p = 2 p gamma_t - 2 gamma_i + p pi (dphi - Phi_p wrapped into [-pi, pi]);
  int N_p d(dphi) = 1. gamma_t = asin(h / eta'), eta' = sqrt(eta^2 - sin^2 theta_i) / cos theta_i.
* Attenuation ``A_p`` (Chiang Eq. 3-6): f the dielectric Fresnel reflectance at cos theta_i
  cos gamma_i and index ``eta``; T = exp(-sigma_a 2 cos gamma_t / cos theta_t) with
  sin theta_t = sin theta_i / eta; A_0 = f, A_1 = (1 - f)^2 T, A_2 = A_1 T f,
  A_3 = A_2 f T / (1 - f T). sigma_a (per unit fibre radius) = eumelanin (0.419, 0.697, 1.37)
  + pheomelanin (0.187, 0.4, 1.05) (d'Eon et al. 2011; Mitsuba's ``hair`` uses the same).

Normalisation. Since dwo = d(sin theta_o) d(phi_o), M_p N_p is a normalised density of ``wo``
for every lobe and int S dwo = a(theta_i, h) = sum_p A_p: the strand's albedo seen from wi.
With no pigment (sigma_a = 0, T = 1), sum_p A_p = f + (1 - f)^2 (1 + f + f^2 / (1 - f)) = 1
exactly, so S is a normalised phase function of wo; with pigment, S = a p where p = S / a is
normalised (per channel) and a <= 1 is the fibre's absorption. ``scatter`` returns S.
As a volume phase function (propagation convention: light travels along d into the event and
leaves along w) this is p(d -> w) = S(wi = w, wo = -d): normalised over the direction the
light came from, which is the variable a path traced from the camera samples. (Chiang's model,
like Mitsuba's ``hair``, is not exactly reciprocal: the attenuation and offset belong to wi.)

The offset h. A curve renderer (Mitsuba ``hair`` on ``bsplinecurve``) gets h from where the ray
hits the fibre; a volume has no hit point, so the event draws h uniform in [-1, 1] and uses the
same h for the light it receives and the direction it scatters to. The phase function the
volume sees is then the far field (d'Eon et al. 2011, Eq. 10): E_h[S] = (1/2) int S dh
(``far_field``, by Gauss-Legendre quadrature); per event, S(.; h) is exact and sampled exactly.

Sampling (d'Eon et al. 2013; Chiang section 4.3), wo given wi: a lobe p with probability
lum(A_p) / sum_q lum(A_q) (Rec. 709 luminance), sin theta_o from M_p exactly (the longitudinal
angle of a von Mises-Fisher sample about the mirror direction of theta_i^(p):
cos Theta = 1 + v log(u + (1 - u) e^(-2/v))), dphi from N_p exactly (logistic inversion; p = 3:
uniform). pdf(wo) = sum_p P_p M_p N_p, and the returned weight is S(wo) / pdf(wo) exactly.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import expit, i0e

P_MAX = 3
EUMELANIN_SIGMA_A = np.array([0.419, 0.697, 1.37])
PHEOMELANIN_SIGMA_A = np.array([0.187, 0.4, 1.05])
LUMINANCE = np.array([0.212671, 0.715160, 0.072169])     # Rec. 709 (Mitsuba's ``luminance``)
SQRT_PI_OVER_8 = float(np.sqrt(np.pi / 8.0))
KEYS = ("eumelanin", "pheomelanin", "longitudinal_roughness", "azimuthal_roughness",
        "scale_tilt", "eta")
MELANIN_KEYS = ("melanin", "redness")


@dataclass(frozen=True)
class HairParams:
    """What a look-dev user sets (Mitsuba ``hair`` names and defaults): pigment concentrations,
    roughness in [0, 1] along and around the strand, cuticle scale tilt in degrees, and the
    fibre's index of refraction. ``from_melanin`` takes Chiang's melanin + redness instead."""

    eumelanin: float = 1.3
    pheomelanin: float = 0.2
    longitudinal_roughness: float = 0.3
    azimuthal_roughness: float = 0.3
    scale_tilt: float = 2.0
    eta: float = 1.55

    def __post_init__(self):
        for k in ("eumelanin", "pheomelanin"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{k}: expected a finite number >= 0, got {v!r}")
        for k in ("longitudinal_roughness", "azimuthal_roughness"):
            v = getattr(self, k)
            if not (np.isfinite(v) and 0.01 <= v <= 1):
                raise ValueError(f"{k}: expected a number in [0.01, 1], got {v!r}")
        if not (np.isfinite(self.scale_tilt) and abs(self.scale_tilt) <= 20):
            raise ValueError(f"scale_tilt: expected degrees in [-20, 20], got {self.scale_tilt!r}")
        if not (np.isfinite(self.eta) and 1.0 < self.eta <= 3.0):
            raise ValueError(f"eta: expected a number in (1, 3], got {self.eta!r}")

    @staticmethod
    def from_melanin(melanin: float, redness: float = 0.0, **kw) -> "HairParams":
        """Chiang et al. 2016 section 4.2: melanin concentration C and redness r in [0, 1]:
        eumelanin = C (1 - r), pheomelanin = C r."""
        if not (np.isfinite(melanin) and melanin >= 0):
            raise ValueError(f"melanin: expected a finite number >= 0, got {melanin!r}")
        if not (np.isfinite(redness) and 0 <= redness <= 1):
            raise ValueError(f"redness: expected a number in [0, 1], got {redness!r}")
        return HairParams(eumelanin=melanin * (1 - redness), pheomelanin=melanin * redness, **kw)

    @staticmethod
    def from_dict(spec: dict) -> "HairParams":
        """From ``KEYS`` (or ``melanin`` + ``redness`` instead of the two pigments); unknown
        keys and bad values raise ValueError whose message starts with the key."""
        for k in spec:
            if k not in KEYS + MELANIN_KEYS:
                raise ValueError(f"{k}: unknown key; valid keys: "
                                 f"{', '.join(KEYS + MELANIN_KEYS)}")
        for k, v in spec.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"{k}: expected a number, got {v!r}")
        kw = {k: float(spec[k]) for k in KEYS if k in spec}
        if "melanin" in spec or "redness" in spec:
            for k in ("eumelanin", "pheomelanin"):
                if k in spec:
                    raise ValueError(f"{k}: give either melanin (+ redness) or eumelanin / "
                                     "pheomelanin, not both")
            return HairParams.from_melanin(float(spec.get("melanin", 1.5)),
                                           float(spec.get("redness", 0.0)), **kw)
        return HairParams(**kw)

    @property
    def sigma_a(self) -> np.ndarray:
        return self.eumelanin * EUMELANIN_SIGMA_A + self.pheomelanin * PHEOMELANIN_SIGMA_A

    def mitsuba_hair(self) -> dict:
        """The same strand as a Mitsuba ``hair`` BSDF dict (the curve baseline's material)."""
        return {"type": "hair", "eumelanin": float(self.eumelanin),
                "pheomelanin": float(self.pheomelanin),
                "longitudinal_roughness": float(self.longitudinal_roughness),
                "azimuthal_roughness": float(self.azimuthal_roughness),
                "scale_tilt": float(self.scale_tilt), "int_ior": float(self.eta),
                "ext_ior": 1.0}


def variances(beta_m):
    """v_0..v_3 of the longitudinal lobes (Chiang Eq. 7)."""
    v0 = (0.726 * beta_m + 0.812 * beta_m ** 2 + 3.7 * beta_m ** 20) ** 2
    return np.array([v0, 0.25 * v0, 4.0 * v0, 4.0 * v0])


def logistic_scale(beta_n):
    """s of the azimuthal logistic (Chiang Eq. 8)."""
    return SQRT_PI_OVER_8 * (0.265 * beta_n + 1.194 * beta_n ** 2 + 5.372 * beta_n ** 22)


def tilted(sin_i, cos_i, p, alpha_deg):
    """(sin, |cos|) of theta_i^(p) = theta_i - 2 alpha, + alpha, + 4 alpha, theta_i (p = 0..3)."""
    k = (-2.0, 1.0, 4.0, 0.0)[p] * np.radians(alpha_deg)
    s = sin_i * np.cos(k) + cos_i * np.sin(k)
    c = cos_i * np.cos(k) - sin_i * np.sin(k)
    return s, np.abs(c)


def log_i0(x):
    """log I_0(x), x >= 0 (scipy's exponentially scaled i0e: no overflow)."""
    x = np.asarray(x, np.float64)
    return np.log(i0e(x)) + x


def longitudinal(sin_i, cos_i, sin_o, cos_o, v):
    """M_p (d'Eon et al. 2011, Eq. 7): density in sin theta_o, peak at theta_o = -theta_i."""
    k = 1.0 / v
    # exp(-k sin_i sin_o) I0(k cos_i cos_o) k / (2 sinh k), as one exponent (no overflow)
    lg = log_i0(k * cos_i * cos_o) - k * sin_i * sin_o - k
    return np.exp(lg) * k / (-np.expm1(-2.0 * k))


def fresnel(cos_t, eta):
    """Unpolarised dielectric reflectance entering a medium of relative index eta > 1."""
    c = np.clip(np.abs(cos_t), 0.0, 1.0)
    ct = np.sqrt(np.maximum(1.0 - (1.0 - c * c) / eta ** 2, 0.0))
    rs = (c - eta * ct) / (c + eta * ct)
    rp = (eta * c - ct) / (eta * c + ct)
    return 0.5 * (rs * rs + rp * rp)


def _geometry(sin_i, cos_i, h, eta):
    cos_i = np.maximum(cos_i, 1e-12)
    eta_p = np.sqrt(np.maximum(eta * eta - sin_i * sin_i, 0.0)) / cos_i
    sin_gt = h / eta_p
    gamma_i = np.arcsin(np.clip(h, -1, 1))
    gamma_t = np.arcsin(np.clip(sin_gt, -1, 1))
    return gamma_i, gamma_t, np.sqrt(np.maximum(1 - sin_gt ** 2, 0.0))


def attenuation(sin_i, cos_i, h, params: HairParams):
    """A_0..A_3 (Chiang Eq. 3-6): array (4, ..., 3)."""
    eta = params.eta
    _, _, cos_gt = _geometry(sin_i, cos_i, h, eta)
    sin_tt = sin_i / eta
    cos_tt = np.sqrt(np.maximum(1 - sin_tt ** 2, 0.0))
    T = np.exp(-params.sigma_a * (2 * cos_gt / cos_tt)[..., None])
    f = fresnel(cos_i * np.sqrt(np.maximum(1 - h * h, 0.0)), eta)[..., None]
    a0 = np.broadcast_to(f, T.shape)
    a1 = (1 - f) ** 2 * T
    a2 = a1 * T * f
    a3 = a2 * f * T / np.maximum(1 - f * T, 1e-30)
    return np.stack([a0, a1, a2, a3])


def wrap_pi(x):
    """x - 2 pi k in [-pi, pi)."""
    return x - 2 * np.pi * np.floor((x + np.pi) / (2 * np.pi))


def logistic(x, s):
    e = np.exp(-np.abs(x) / s)
    return e / (s * (1 + e) ** 2)


def logistic_cdf(x, s):
    return expit(x / s)


def azimuthal(dphi, p, s, gamma_i, gamma_t):
    """N_p (Chiang Eq. 12): trimmed logistic about Phi_p, density in dphi over one turn."""
    phi = wrap_pi(dphi - (2 * p * gamma_t - 2 * gamma_i + p * np.pi))
    return logistic(phi, s) / (logistic_cdf(np.pi, s) - logistic_cdf(-np.pi, s))


def frame(t):
    """Right-handed orthonormal (x, y) about unit t (Duff et al. 2017, as Mitsuba's Frame3f)."""
    t = np.asarray(t, np.float64)
    sign = np.where(t[..., 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + t[..., 2])
    b = t[..., 0] * t[..., 1] * a
    x = np.stack([1 + sign * t[..., 0] ** 2 * a, sign * b, -sign * t[..., 0]], -1)
    y = np.stack([b, sign + t[..., 1] ** 2 * a, -t[..., 1]], -1)
    return x, y


def _angles(wi, wo, t):
    x, y = frame(t)
    sin_i, sin_o = np.sum(wi * t, -1), np.sum(wo * t, -1)
    cos_i = np.sqrt(np.maximum(1 - sin_i ** 2, 0.0))
    cos_o = np.sqrt(np.maximum(1 - sin_o ** 2, 0.0))
    phi_i = np.arctan2(np.sum(wi * y, -1), np.sum(wi * x, -1))
    phi_o = np.arctan2(np.sum(wo * y, -1), np.sum(wo * x, -1))
    return sin_i, cos_i, sin_o, cos_o, phi_o - phi_i


def _lobes(wi, wo, t, h, params):
    """Per lobe (M_p N_p  [density of wo], A_p [rgb]); arguments broadcast together."""
    wi, wo, t = (np.asarray(a, np.float64) for a in (wi, wo, t))
    shape = np.broadcast_shapes(wi.shape[:-1], wo.shape[:-1], t.shape[:-1], np.shape(h))
    wi, wo, t = (np.broadcast_to(a, shape + (3,)) for a in (wi, wo, t))
    h = np.broadcast_to(np.asarray(h, np.float64), shape)
    sin_i, cos_i, sin_o, cos_o, dphi = _angles(wi, wo, t)
    v = variances(params.longitudinal_roughness)
    s = logistic_scale(params.azimuthal_roughness)
    gamma_i, gamma_t, _ = _geometry(sin_i, cos_i, h, params.eta)
    A = attenuation(sin_i, cos_i, h, params)
    dens = []
    for p in range(P_MAX + 1):
        si, ci = tilted(sin_i, cos_i, p, params.scale_tilt)
        M = longitudinal(si, ci, sin_o, cos_o, v[p])
        N = azimuthal(dphi, p, s, gamma_i, gamma_t) if p < P_MAX else 1 / (2 * np.pi)
        dens.append(M * N)
    return np.stack(dens), A


def scatter(wi, wo, t, h, params: HairParams):
    """S(wi, wo; h), rgb per steradian of wo (..., 3): the strand's scattering function."""
    dens, A = _lobes(wi, wo, t, h, params)
    return np.sum(dens[..., None] * A, axis=0)


def lobe_probabilities(A):
    lum = A @ LUMINANCE
    return lum / np.sum(lum, axis=0)


def pdf(wi, wo, t, h, params: HairParams):
    """Density of ``sample``'s directions wo per steradian."""
    dens, A = _lobes(wi, wo, t, h, params)
    return np.sum(dens * lobe_probabilities(A), axis=0)


def albedo(wi, t, h, params: HairParams):
    """a(theta_i, h) = int S dwo = sum_p A_p (rgb); 1 without pigment."""
    sin_i = np.sum(np.asarray(wi, np.float64) * np.asarray(t, np.float64), -1)
    cos_i = np.sqrt(np.maximum(1 - sin_i ** 2, 0.0))
    return np.sum(attenuation(sin_i, cos_i, np.asarray(h, np.float64), params), axis=0)


def trimmed_logistic_sample(u, s):
    k = logistic_cdf(np.pi, s) - logistic_cdf(-np.pi, s)
    with np.errstate(divide="ignore"):
        x = -s * np.log(1.0 / (u * k + logistic_cdf(-np.pi, s)) - 1.0)
    return np.clip(x, -np.pi, np.pi)


def sample(wi, t, h, u, params: HairParams):
    """(wo, weight = S(wo) / pdf(wo), pdf(wo)) given wi, from uniforms u = (u0, u1, u2, u3)."""
    wi, t = np.asarray(wi, np.float64), np.asarray(t, np.float64)
    u0, u1, u2, u3 = (np.asarray(a, np.float64) for a in u)
    x, y = frame(t)
    sin_i = np.sum(wi * t, -1)
    cos_i = np.sqrt(np.maximum(1 - sin_i ** 2, 0.0))
    phi_i = np.arctan2(np.sum(wi * y, -1), np.sum(wi * x, -1))
    h = np.asarray(h, np.float64)
    P = lobe_probabilities(attenuation(sin_i, cos_i, h, params))
    cdf = np.cumsum(P, axis=0)
    p = np.minimum(np.sum(u0[None] >= cdf[:-1], axis=0), P_MAX)
    v = variances(params.longitudinal_roughness)[p]
    s = logistic_scale(params.azimuthal_roughness)
    tl = [tilted(sin_i, cos_i, q, params.scale_tilt) for q in range(P_MAX + 1)]
    si = np.choose(p, [a[0] for a in tl])
    ci = np.choose(p, [a[1] for a in tl])
    with np.errstate(divide="ignore"):
        cos_big = np.clip(1 + v * np.log(u1 + (1 - u1) * np.exp(-2 / v)), -1, 1)
    sin_big = np.sqrt(np.maximum(1 - cos_big ** 2, 0.0))
    sin_o = np.clip(-cos_big * si + sin_big * np.cos(2 * np.pi * u2) * ci, -1, 1)
    cos_o = np.sqrt(np.maximum(1 - sin_o ** 2, 0.0))
    gamma_i, gamma_t, _ = _geometry(sin_i, cos_i, h, params.eta)
    dphi = np.where(p < P_MAX, 2 * p * gamma_t - 2 * gamma_i + p * np.pi
                    + trimmed_logistic_sample(u3, s), 2 * np.pi * u3)
    phi_o = phi_i + dphi
    wo = (cos_o * np.cos(phi_o))[..., None] * x + (cos_o * np.sin(phi_o))[..., None] * y \
        + sin_o[..., None] * t
    pd = pdf(wi, wo, t, h, params)
    val = scatter(wi, wo, t, h, params)
    weight = np.where((pd > 0)[..., None], val / np.where(pd > 0, pd, 1.0)[..., None], 0.0)
    return wo, weight, pd


def far_field(wi, wo, t, params: HairParams, nodes: int = 64):
    """E_h[S] = (1/2) int_{-1}^{1} S(wi, wo; h) dh (d'Eon et al. 2011 Eq. 10), Gauss-Legendre."""
    x, wt = np.polynomial.legendre.leggauss(nodes)
    wi, wo, t = (np.asarray(a, np.float64) for a in (wi, wo, t))
    out = 0.0
    for hk, wk in zip(x, wt):
        out = out + 0.5 * wk * scatter(wi, wo, t, np.full(wi.shape[:-1], hk), params)
    return out
