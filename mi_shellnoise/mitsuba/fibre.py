"""Dr.Jit twin of ``model.fibre``: the hair lobes (R, TT, TRT, rest) as a phase function of the
strand axis, traced (``cuda_ad_rgb`` runs the same code: no Python branch on lane values).

Term for term ``model/fibre.py`` (its docstring states the model, its normalisation and the
sampling; the same BSDF-style convention: ``wi`` towards the viewer, ``wo`` towards the light);
``phase.Phase`` maps it to the propagation convention of the phase functions. The differences are float32 and the Bessel function: log I_0 uses Abramowitz and
Stegun 9.8.1 / 9.8.2 (relative error < 2e-7) and the longitudinal exponent is written as
-k (1 - cos(theta_i + theta_o)) near the peak so that thin lobes (k = 1 / v in the thousands)
keep float32 precision. The parameters live in opaque device scalars (``set``): a look-dev edit
of pigment, roughness or tilt changes values, not the compiled kernel.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..model import fibre as spec

INV_2PI = float(1.0 / (2.0 * np.pi))
TWO_PI = float(2.0 * np.pi)
PI = float(np.pi)
LUM = [float(x) for x in spec.LUMINANCE]
# Abramowitz & Stegun 9.8.1 (|x| <= 3.75, in (x / 3.75)^2) and 9.8.2 (x >= 3.75, in 3.75 / x)
I0_SMALL = (1.0, 3.5156229, 3.0899424, 1.2067492, 0.2659732, 0.0360768, 0.0045813)
I0_LARGE = (0.39894228, 0.01328592, 0.00225319, -0.00157565, 0.00916281, -0.02057706,
            0.02635537, -0.01647633, 0.00392377)


def _poly(x, coeffs):
    r = mi.Float(coeffs[-1])
    for c in coeffs[-2::-1]:
        r = dr.fma(r, x, c)
    return r


class HairLobes:
    """The traced lobes for one ``model.fibre.HairParams``."""

    def __init__(self, params: spec.HairParams | None = None):
        self.set(params or spec.HairParams())

    def set(self, params: spec.HairParams):
        """Upload the derived constants (float64 on the host, then opaque float32 scalars)."""
        self.params = params
        v = spec.variances(params.longitudinal_roughness)
        s = spec.logistic_scale(params.azimuthal_roughness)
        op = lambda x: dr.opaque(mi.Float, float(x))              # noqa: E731
        self.k = [op(1.0 / x) for x in v]
        self.v = [op(x) for x in v]
        self.norm_k = [op(1.0 / -np.expm1(-2.0 / x)) for x in v]  # 1 / (1 - e^(-2k))
        tilt = [(-2.0, 1.0, 4.0, 0.0)[p] * np.radians(params.scale_tilt) for p in range(4)]
        self.tilt_sin = [op(np.sin(a)) for a in tilt]
        self.tilt_cos = [op(np.cos(a)) for a in tilt]
        self.s = op(s)
        self.trim = op(1.0 / (spec.logistic_cdf(np.pi, s) - spec.logistic_cdf(-np.pi, s)))
        self.cdf_lo = op(spec.logistic_cdf(-np.pi, s))
        self.trim_k = op(spec.logistic_cdf(np.pi, s) - spec.logistic_cdf(-np.pi, s))
        self.eta = op(params.eta)
        self.sigma_a = [op(x) for x in params.sigma_a]

    # ------------------------------------------------------------------ the terms
    @staticmethod
    def log_i0_parts(c):
        """(I_0(c) for c < 3.75, log(I_0(c)) - c for c >= 3.75), each argument clamped to its
        range so the branch not selected stays finite."""
        cs = dr.minimum(c, 3.75) * (1.0 / 3.75)
        cl = dr.maximum(c, 3.75)
        return _poly(cs * cs, I0_SMALL), dr.log(_poly(3.75 / cl, I0_LARGE)) - 0.5 * dr.log(cl)

    def longitudinal(self, sin_i, cos_i, sin_o, cos_o, p):
        """M_p, a density in sin theta_o (``model.fibre.longitudinal``)."""
        k = self.k[p]
        c = k * cos_i * cos_o
        i0_small, log_i0_rest = self.log_i0_parts(c)
        cos_a = cos_i * cos_o - sin_i * sin_o                  # cos(theta_i + theta_o)
        sin_a = sin_i * cos_o + cos_i * sin_o
        one_minus = dr.select(cos_a > 0, sin_a * sin_a / (1.0 + dr.maximum(cos_a, 0.0)),
                              1.0 - cos_a)
        large = dr.exp(log_i0_rest - k * one_minus)              # c - k s_i s_o - k = -k(1-cos a)
        small = dr.exp(-k * sin_i * sin_o - k) * i0_small
        return dr.select(c >= 3.75, large, small) * k * self.norm_k[p]

    def tilted(self, sin_i, cos_i, p):
        s = sin_i * self.tilt_cos[p] + cos_i * self.tilt_sin[p]
        c = cos_i * self.tilt_cos[p] - sin_i * self.tilt_sin[p]
        return s, dr.abs(c)

    @staticmethod
    def fresnel(cos_t, eta):
        c = dr.clip(dr.abs(cos_t), 0.0, 1.0)
        ct = dr.safe_sqrt(1.0 - (1.0 - c * c) / (eta * eta))
        rs = (c - eta * ct) / (c + eta * ct)
        rp = (eta * c - ct) / (eta * c + ct)
        return 0.5 * (rs * rs + rp * rp)

    def geometry(self, sin_i, cos_i, h):
        """(gamma_i, gamma_t, cos gamma_t)."""
        eta = self.eta
        eta_p = dr.safe_sqrt(eta * eta - sin_i * sin_i) / dr.maximum(cos_i, 1e-12)
        sin_gt = h / eta_p
        return (dr.safe_asin(h), dr.safe_asin(sin_gt), dr.safe_sqrt(1.0 - sin_gt * sin_gt))

    def attenuation(self, sin_i, cos_i, h, cos_gt):
        """A_0..A_3 (mi.Color3f each)."""
        eta = self.eta
        sin_tt = sin_i / eta
        cos_tt = dr.safe_sqrt(1.0 - sin_tt * sin_tt)
        length = 2.0 * cos_gt / cos_tt
        T = mi.Color3f(*[dr.exp(-sa * length) for sa in self.sigma_a])
        f = self.fresnel(cos_i * dr.safe_sqrt(1.0 - h * h), eta)
        a0 = mi.Color3f(f)
        a1 = dr.square(1.0 - f) * T
        a2 = a1 * T * f
        a3 = a2 * f * T / dr.maximum(1.0 - f * T, 1e-30)
        return [a0, a1, a2, a3]

    def azimuthal(self, dphi, p, gamma_i, gamma_t):
        x = dphi - (2.0 * p * gamma_t - 2.0 * gamma_i + p * PI)
        x = x - TWO_PI * dr.floor((x + PI) * INV_2PI)
        e = dr.exp(-dr.abs(x) / self.s)
        return e / (self.s * dr.square(1.0 + e)) * self.trim

    @staticmethod
    def _lum(c):
        return LUM[0] * c[0] + LUM[1] * c[1] + LUM[2] * c[2]

    def _incident(self, wi, t, h):
        frame = mi.Frame3f(t)
        wi = frame.to_local(wi)
        sin_i = dr.clip(wi.z, -1.0, 1.0)
        cos_i = dr.safe_sqrt(1.0 - sin_i * sin_i)
        gamma_i, gamma_t, cos_gt = self.geometry(sin_i, cos_i, h)
        A = self.attenuation(sin_i, cos_i, h, cos_gt)
        return frame, sin_i, cos_i, dr.atan2(wi.y, wi.x), gamma_i, gamma_t, A

    def _lobes(self, inc, wo):
        frame, sin_i, cos_i, phi_i, gamma_i, gamma_t, A = inc
        wo = frame.to_local(wo)
        sin_o = dr.clip(wo.z, -1.0, 1.0)
        cos_o = dr.safe_sqrt(1.0 - sin_o * sin_o)
        dphi = dr.atan2(wo.y, wo.x) - phi_i
        dens = []
        for p in range(spec.P_MAX + 1):
            si, ci = self.tilted(sin_i, cos_i, p)
            M = self.longitudinal(si, ci, sin_o, cos_o, p)
            N = self.azimuthal(dphi, p, gamma_i, gamma_t) if p < spec.P_MAX else INV_2PI
            dens.append(M * N)
        return dens

    @staticmethod
    def _finite(x):
        return dr.select(dr.isfinite(x), x, 0.0)

    def _eval_pdf(self, inc, wo):
        A = inc[-1]
        dens = self._lobes(inc, wo)
        lum = [self._lum(a) for a in A]
        total = dr.maximum(lum[0] + lum[1] + lum[2] + lum[3], 1e-30)
        val = mi.Color3f(0.0)
        pd = mi.Float(0.0)
        for p in range(spec.P_MAX + 1):
            val += dens[p] * A[p]
            pd += dens[p] * lum[p]
        return mi.Color3f(self._finite(val)), self._finite(pd / total)

    # ------------------------------------------------------------------ the API
    # BSDF convention (``model.fibre``): wi towards the viewer, wo towards the light.
    def eval(self, wi, wo, t, h):
        """S(wi, wo; h): rgb per steradian of wo (``model.fibre.scatter``)."""
        return self._eval_pdf(self._incident(wi, t, h), wo)[0]

    def pdf(self, wi, wo, t, h):
        """Density of ``sample``'s wo given wi (``model.fibre.pdf``)."""
        return self._eval_pdf(self._incident(wi, t, h), wo)[1]

    def eval_pdf(self, wi, wo, t, h):
        return self._eval_pdf(self._incident(wi, t, h), wo)

    def albedo(self, wi, t, h):
        """a = sum_p A_p (rgb)."""
        A = self._incident(wi, t, h)[-1]
        return A[0] + A[1] + A[2] + A[3]

    def sample(self, wi, t, h, u0, u1, u2, u3):
        """(wo, weight = S(wo) / pdf(wo), pdf(wo)) given wi (``model.fibre.sample``)."""
        inc = self._incident(wi, t, h)
        frame, sin_i, cos_i, phi_i, gamma_i, gamma_t, A = inc
        lum = [self._lum(a) for a in A]
        total = dr.maximum(lum[0] + lum[1] + lum[2] + lum[3], 1e-30)
        # lobe p: the first with u0 < cdf_p (sum of lobe probabilities up to p)
        p = mi.UInt32(0)
        acc = mi.Float(0.0)
        for q in range(spec.P_MAX):
            acc += lum[q] / total
            p += mi.UInt32(dr.select(u0 >= acc, 1, 0))
        si = mi.Float(0.0)
        ci = mi.Float(0.0)
        v = mi.Float(0.0)
        for q in range(spec.P_MAX + 1):
            s_q, c_q = self.tilted(sin_i, cos_i, q)
            m = p == q
            si = dr.select(m, s_q, si)
            ci = dr.select(m, c_q, ci)
            v = dr.select(m, self.v[q], v)
        cos_big = dr.clip(1.0 + v * dr.log(u1 + (1.0 - u1) * dr.exp(-2.0 / v)), -1.0, 1.0)
        sin_big = dr.safe_sqrt(1.0 - cos_big * cos_big)
        sin_o = dr.clip(-cos_big * si + sin_big * dr.cos(TWO_PI * u2) * ci, -1.0, 1.0)
        cos_o = dr.safe_sqrt(1.0 - sin_o * sin_o)
        x = -self.s * dr.log(1.0 / (u3 * self.trim_k + self.cdf_lo) - 1.0)
        x = dr.clip(x, -PI, PI)
        pf = mi.Float(p)
        dphi = dr.select(p < spec.P_MAX, 2.0 * pf * gamma_t - 2.0 * gamma_i + pf * PI + x,
                         TWO_PI * u3)
        sp, cp = dr.sincos(phi_i + dphi)
        wo = frame.to_world(mi.Vector3f(cos_o * cp, cos_o * sp, sin_o))
        val, pd = self._eval_pdf(inc, wo)
        weight = dr.select(pd > 0, val / dr.select(pd > 0, pd, 1.0), 0.0)
        return wo, mi.Color3f(weight), pd
