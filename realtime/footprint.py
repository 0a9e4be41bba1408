"""The pixel footprint of a splat: float64 twin of the GLSL in shaders/common.glsl.

A box-filtered reference (Mitsuba's ``box`` rfilter, the oracle's ``spp_grid``) makes a pixel
the average over its area of the radiance, a very non-linear function of sub-pixel kernels.
A splatting method evaluates each kernel along the ray through the pixel centre, so it must
first convolve the kernel with the pixel. Two parts:

1. **The filter.** A Gaussian's line integrals (optical depth seen through the image) are its
   projected 2D Gaussian; convolving that with the pixel box, approximated by the Gaussian of
   the same variance (1/12 px^2 per axis, ``PIXEL_VARIANCE``), is dilating each 3D axis
   ``s -> sqrt(s^2 + sigma^2)`` with sigma the world size of sqrt(1/12) px at the Gaussian's
   depth (Eq. 4, docs/MODEL.md s10; the old default was a tuned 0.3 px^2).

2. **Coverage, not optical depth.** Filtering the optical depth tau and taking 1 - exp(-tau)
   is exact only for faint kernels: for a sub-pixel kernel of peak optical depth tau0 the
   pixel's opacity is the area average of 1 - exp(-tau), whose integral over the image is

       A = integral (1 - exp(-tau0 g(x))) dx = 2 pi P Ein(tau0),      (g: unit-peak Gaussian)
       Ein(x) = integral_0^x (1 - e^-t) / t dt = E1(x) + ln x + gamma,

   P = sqrt(det) of the projected covariance, against the optical-depth integral 2 pi P tau0
   (Ein(x) < x: a kernel of tau0 = 1.5 covers 72 % of what its mass says). The box filter
   keeps that integral exactly, so the filtered kernel is taken as the Gaussian in optical
   depth with the filtered covariance (projected area factor P' >= P) whose opacity integral is
   A: peak tau0' with P' Ein(tau0') = P Ein(tau0), i.e. the Gaussian's mass times

       c = tau0' / (rho tau0),   tau0' = Ein^-1(rho Ein(tau0)),   rho = P / P'.

   Exact in both limits: a kernel much larger than the pixel (rho -> 1: c -> 1, the pixel-centre
   value), and a sub-pixel one (rho -> 0: the filter's shape carrying exactly the kernel's
   coverage A). In between, the shape is the filtered Gaussian's, the total coverage exact.
   Its spread too (``moment_filter``, the shaders' Gaussian filter): a dense kernel's opacity
   1 - exp(-tau) is wider than its optical depth (covariance kappa Sigma, kappa = F1 / Ein
   from 1 when faint to 2.37 saturated), and the box adds its variance to the opacity's, so
   the filtered kernel is the Gaussian of optical depth whose opacity has both the integral A
   and the covariance kappa0 Sigma + B: covariance (kappa0 Sigma + B) / kappa1, peak t. Adding
   B to Sigma alone (the plain dilation) keeps A but narrows a dense elongated kernel's long
   axis by 11 to 38 % (a grass blade's tip loses its coverage to its sides).
   A sheet seen edge-on has P = 0, so A = 0: no coverage (its truncated line integral stays
   finite; in the limit it is a line of zero width). Truncation at r_c is left out of A
   (0.3 % of the mass at r_c = 3).

3. **The box's shape** (footprint "box", the default). A Gaussian smaller than the pixel must
   deposit its coverage in the pixel it lies in, wherever in it (the box is a partition of
   unity; its Gaussian approximation at 1/12 px^2 deposits 0.4x to 1.9x depending on the
   sub-pixel position). Per fragment the filtered optical depth is multiplied by the exact box
   over its Gaussian approximation per axis (erf of the box over the projected marginals, their
   correlation folded in so that their product keeps the determinant), and the mass factor is
   taken from ``box_table``: the box-shaped profile's own opacity integral solved numerically
   (2.5 % better than the Gaussian's c for dense pixel-sized kernels). Both are blended in for
   Gaussians under 0.7 box widths (fully under 0.35), on the plain dilation the table was
   solved for (the moment factors blended out with it): for wider ones the Gaussian filter is
   exact to its ripple 2 exp(-2 pi^2 (s^2 + 1/12)) and an axis-aligned box stand-in would
   misshape elongated, rotated kernels (grass blades).

The direction of projection is the ray to the Gaussian's centre (one value per Gaussian and
view, computed in the vertex shader). Compositing several kernels in one pixel multiplies
their pixel-averaged transmittances: exact in expectation for kernels placed independently
within the pixel, which fur and grass are, but not for kernels that overlap the same part of
a pixel (a silhouette, stacked blades): supersampling or sub-pixel coverage masks handle those.
"""
from __future__ import annotations

import numpy as np
from scipy.special import erf

PIXEL_VARIANCE = 1.0 / 12.0       # px^2 per axis: the pixel box's variance
EULER_GAMMA = 0.5772156649015329
TAU_CAP = 1e4                     # shaders/common.glsl: optical depths are capped there

# Abramowitz & Stegun 5.1.54: x e^x E1(x) = P(x) / Q(x) + eps, |eps| < 2e-8 for x >= 1
_A = (8.5733287401, 18.0590169730, 8.6347608925, 0.2677737343)
_B = (9.5733223454, 25.6329561486, 21.0996530827, 3.9584969228)


def ein(x):
    """Ein(x) = int_0^x (1 - e^-t)/t dt (the series below 1, E1 + ln x + gamma above)."""
    x = np.asarray(x, np.float64)
    xs = np.minimum(x, 1.0)
    term, s = xs.copy(), xs.copy()
    for n in range(2, 12):                     # x^n / (n n!) alternating: < 3e-9 at x = 1
        term = -term * xs * (n - 1) / (n * n)
        s = s + term
    xl = np.maximum(x, 1.0)
    p = (((xl + _A[0]) * xl + _A[1]) * xl + _A[2]) * xl + _A[3]
    q = (((xl + _B[0]) * xl + _B[1]) * xl + _B[2]) * xl + _B[3]
    big = p / q * np.exp(-xl) / xl + np.log(xl) + EULER_GAMMA
    return np.where(x < 1.0, s, big)


def ein_inv(y, iterations: int = 3):
    """x >= 0 with Ein(x) = y: Newton from a two-sided start (3 steps: 1e-11 relative over
    x in [1e-8, 1e4] in float64; Ein is concave, so the steps cannot overshoot far)."""
    y = np.maximum(np.asarray(y, np.float64), 0.0)
    # start: Ein(x) ~ x - x^2/4 below, ~ ln x + gamma above
    x = np.where(y < 1.0, y * (1.0 + 0.25 * y + 0.0625 * y * y), np.exp(np.maximum(y, 1.0) - EULER_GAMMA))
    x = np.maximum(x, 1e-30)
    for _ in range(iterations):
        f = ein(x) - y
        dfdx = np.where(x < 1e-4, 1.0 - 0.5 * x, -np.expm1(-x) / x)       # (1 - e^-x) / x
        x = np.maximum(x - f / np.maximum(dfdx, 1e-30), 0.5 * x)       # never below x / 2
    return np.where(y > 0, x, 0.0)


def mass_in_rc(rc):
    """Fraction of a 3D Gaussian's mass within Mahalanobis radius rc (chi-square, 3 dof): the
    mass of a truncated Gaussian's projection (0.9707 at rc = 3)."""
    return float(erf(rc / np.sqrt(2)) - np.sqrt(2 / np.pi) * rc * np.exp(-0.5 * rc * rc))


def ein_rc(x, rc):
    """Opacity integral of a Gaussian truncated at rc, over 2 pi P, for peak optical depth x
    (untruncated): the disc of radius rc of the untruncated profile, Ein(x) - Ein(x e^-U),
    U = rc^2 / 2, times mc / (1 - e^-U) so that faint kernels get their truncated mass mc x
    exactly. Measured against quadrature of the truncated profile at rc = 3: within 2.5 %
    (x = 1e-4 .. 1e4; the rim's erf fades faster than the disc's edge)."""
    x = np.asarray(x, np.float64)
    q = np.exp(-0.5 * rc * rc)
    return mass_in_rc(rc) / (1 - q) * (ein(x) - ein(x * q))


def ein_rc_inv(y, rc, iterations: int = 4):
    """x with ein_rc(x, rc) = y (y below its supremum): Newton from Ein's inverse, each step
    kept within [x / 2, 4 x] (ein_rc saturates at rc^2 / 2 mc / (1 - e^-U))."""
    y = np.maximum(np.asarray(y, np.float64), 0.0)
    q = np.exp(-0.5 * rc * rc)
    K = mass_in_rc(rc) / (1 - q)
    x = np.maximum(ein_inv(y / K), 1e-30)
    for _ in range(iterations):
        f = ein_rc(x, rc) - y
        d = K * (-np.expm1(-x) + np.expm1(-x * q)) / x
        x = np.clip(x - f / np.maximum(d, 1e-30), 0.5 * x, 4.0 * x)
    return np.where(y > 0, x, 0.0)


F1_SPLIT = 4.0                    # f1: series below, asymptotic expansion above


def f1(x):
    """F1(x) = int_0^inf u (1 - exp(-x e^-u)) du, the second moment of the opacity profile
    1 - exp(-x g) of a unit-peak 2D Gaussian g (per axis, over 2 pi): sum (-1)^(n+1) x^n / (n! n^2)
    below F1_SPLIT (x F1'(x) = Ein(x) term by term), (ln x)^2 / 2 + gamma ln x + gamma^2 / 2 +
    pi^2 / 12 above (the rest is O(e^-x): 3e-4 relative at 4)."""
    x = np.asarray(x, np.float64)
    xs = np.minimum(x, F1_SPLIT)
    term, s = xs.copy(), xs.copy()
    for n in range(2, 22):                     # x^n / (n n!) -> x^n / (n^2 n!): < 1e-9 at 4
        term = -term * xs * (n - 1) * (n - 1) / (n * n * n)
        s = s + term
    lx = np.log(np.maximum(x, F1_SPLIT))
    big = 0.5 * lx * lx + EULER_GAMMA * lx + 0.5 * EULER_GAMMA ** 2 + np.pi ** 2 / 12
    return np.where(x < F1_SPLIT, s, big)


def _trunc(rc):
    U = 0.5 * rc * rc
    q = np.exp(-U)
    return U, q, mass_in_rc(rc) / (1 - q)


def f1_rc(x, rc):
    """The second moment of the truncated profile over 2 pi P (per axis, in units of the
    covariance), ein_rc's disc of radius rc: int_0^U u (1 - exp(-x e^-u)) du =
    F1(x) - F1(x q) - U Ein(x q), times ein_rc's mc / (1 - q)."""
    x = np.asarray(x, np.float64)
    U, q, K = _trunc(rc)
    return K * (f1(x) - f1(x * q) - U * ein(x * q))


def kappa(x, rc):
    """How much wider than its Gaussian of optical depth a kernel's opacity is: the opacity
    profile's covariance over the Gaussian's, f1_rc / ein_rc, normalised to 1 for faint kernels
    (1 - U q / (1 - q) there); grows like ln(x) / 2 (2.37 at saturation, r_c = 3)."""
    x = np.asarray(x, np.float64)
    U, q, _ = _trunc(rc)
    k0 = 1 - U * q / (1 - q)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = f1_rc(x, rc) / ein_rc(x, rc) / k0
    return np.where(x > 1e-6, r, 1.0)


def moment_peak(y, tau0, rc, iterations: int = 5):
    """t in (0, tau0] with H(t) = ein_rc(t) / kappa(t) = y (y <= H(tau0)): the peak of the
    moment-matched filtered Gaussian. Newton on ln H in ln t from the tangent at tau0 (ln H is
    concave: that lands left of the root, then climbs to it), kept in [y / mc, tau0]
    (H(t) <= mc t). 5 steps (the GLSL's): H within 1e-6 but for saturated kernels far wider
    than the pixel (rho > 0.98, tau0 > 700: H flat, 0.6 %)."""
    y = np.maximum(np.asarray(y, np.float64), 0.0)
    tau0 = np.asarray(tau0, np.float64)
    U, q, K = _trunc(rc)
    mc = mass_in_rc(rc)
    lo = np.log(np.maximum(y / mc, 1e-30))
    hi = np.log(np.maximum(tau0, 1e-30))
    ly = np.log(np.maximum(y / (1 - U * q / (1 - q)), 1e-300))

    def step(s):
        t = np.exp(s)
        E, Fm = ein_rc(t, rc), f1_rc(t, rc)
        tE = -K * np.exp(-t * q) * np.expm1(-t * (1 - q))          # t dE/dt
        tF = K * (ein(t) - ein(t * q) + U * np.expm1(-t * q))      # t dF/dt (t F1' = Ein)
        g = 2 * np.log(np.maximum(E, 1e-300)) - np.log(np.maximum(Fm, 1e-300)) - ly
        dg = 2 * tE / np.maximum(E, 1e-300) - tF / np.maximum(Fm, 1e-300)
        return np.clip(s - g / np.maximum(dg, 1e-6), lo, hi)
    s = step(hi)                 # the tangent at tau0: left of the root (g concave), then up
    for _ in range(iterations - 1):
        s = step(s)
    return np.where(y > 0, np.exp(s), 0.0)


def moment_filter(tau0, P, Pm, rc):
    """The moment-matched pixel filter of one Gaussian (footprint "gauss", and "box" above
    its box's width; the GLSL twin is common.glsl kernel_footprint): the box-filtered opacity
    of a kernel has its opacity integral A = 2 pi P ein_rc(tau0) and covariance
    kappa0 Sigma + B (B = 1/12 px^2 per axis: the box's variance adds to the opacity's), and
    the filtered kernel is the Gaussian of optical depth that has both: covariance
    (kappa0 Sigma + B) / kappa1, kappa1 = kappa(t), peak t with H(t) = (P / Pm) ein_rc(tau0),
    Pm = sqrt(det(kappa0 Sigma + B)) (3D scales sqrt(kappa0 s^2 + sigma^2) / sqrt(kappa1)).
    Returns (t, kappa1, c): c = t / (rho kappa1 tau0), rho = P / Pm, the mass factor."""
    tau0, P, Pm = (np.asarray(v, np.float64) for v in (tau0, P, Pm))
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.where(Pm > 0, P / Pm, 1.0)
        t = moment_peak(rho * ein_rc(tau0, rc), tau0, rc)
        k1 = kappa(t, rc)
        c = np.where(rho * tau0 > 0, t / (rho * k1 * tau0), 1.0)
    return t, k1, c


def projected_area(s, dR):
    """P = sqrt(det) of the covariance R diag(s)^2 R^T projected along the unit direction d,
    dR = R^T d: sqrt(|Sigma| d^T Sigma^-1 d), finite for a sheet (one s = 0)."""
    s, dR = np.asarray(s, np.float64), np.asarray(dR, np.float64)
    sx, sy, sz = s[..., 0], s[..., 1], s[..., 2]
    return np.sqrt((dR[..., 0] * sy * sz) ** 2 + (dR[..., 1] * sx * sz) ** 2
                   + (dR[..., 2] * sx * sy) ** 2)


def gauss_scale(tau0, rho, rc):
    """Mass factor c of the Gaussian filter (footprint "gauss"): the filtered Gaussian (peak
    rho tau0 c, projected area P / rho) keeps the opacity integral, P' ein_rc(tau1) =
    P ein_rc(tau0), c = tau1 / (rho tau0)."""
    tau0, rho = np.asarray(tau0, np.float64), np.asarray(rho, np.float64)
    tau1 = ein_rc_inv(rho * ein_rc(tau0, rc), rc)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(rho * tau0 > 0, tau1 / (rho * tau0), 1.0)


def truncated_coverage(tau0, rc):
    """Opacity integral over 2 pi P of a Gaussian truncated at rc (projected profile
    tau0 e^-u erf(sqrt(rc^2/2 - u)), u = e2 / 2), by Gauss-Legendre quadrature in u (64
    points, to 1e-6 relative): the exact value ein_rc approximates."""
    tau0 = np.atleast_1d(np.asarray(tau0, np.float64))
    U = 0.5 * rc * rc
    x, w = np.polynomial.legendre.leggauss(64)
    # u = U (1 - s^2) puts the nodes densest at the rim, where erf's square root has its kink
    sq = 0.5 * (x + 1)                               # s in (0, 1)
    u = U * (1 - sq * sq)
    du = U * 2 * sq * 0.5 * w
    prof = np.exp(-u) * erf(np.sqrt(np.maximum(U - u, 0.0)))
    return np.sum(-np.expm1(-tau0[:, None] * prof[None]) * du[None], axis=1)


BOX_SIGMA_MAX = 2.0              # px (in box widths): wider Gaussians take the Gaussian factor
BOX_TABLE = (24, 33)             # samples of each sigma axis and of log10 tau0 in [-4, 4]


def box_sigma_axis(n=BOX_TABLE[0]):
    """The table's sigma samples (box widths): sigma = u / (2 (1 - u)), u uniform in [0, 0.8]."""
    u = np.linspace(0.0, 0.8, n)
    return np.maximum(0.5 * u / (1 - u), 1e-3)


def box_table(rc, n_sigma=BOX_TABLE[0], n_tau=BOX_TABLE[1], grid=128):
    """Mass factor c of the pixel box (footprint "box"), float32 (n_sigma, n_sigma, n_tau), axes
    (sigma_y, sigma_x, log10 tau0): the filtered profile the fragments draw, c M (box * N(sx^2))
    (box * N(sy^2)) x the dilated Gaussian's truncation at rc, keeps the kernel's exact opacity
    integral 2 pi sx sy truncated_coverage(tau0) (sigmas in box widths, axis-aligned; solved on
    a grid of the profile, numerically). Limits: c -> 1 for wide or faint Gaussians, the flat
    box -ln(1 - A) / M for dense sub-pixel ones."""
    sig = box_sigma_axis(n_sigma)
    tau0 = 10.0 ** np.linspace(-4, 4, n_tau)
    b2 = 1.0 / 12
    E = truncated_coverage(tau0, rc)
    Ts = np.geomspace(1e-16, 1e8, 97)
    out = np.zeros((n_sigma, n_sigma, n_tau))
    prof = []
    for sg in sig:
        v = sg * sg + b2
        h = rc * np.sqrt(v)
        x = (np.arange(grid) + 0.5) / grid * 2 * h - h
        k = 0.5 * (erf((x + 0.5) / (np.sqrt(2) * sg)) - erf((x - 0.5) / (np.sqrt(2) * sg)))
        prof.append((x, k, v, 2 * h / grid))
    for i in range(n_sigma):
        xi, ki, vi, di = prof[i]
        for j in range(i + 1):
            xj, kj, vj, dj = prof[j]
            e2 = xi[:, None] ** 2 / vi + xj[None, :] ** 2 / vj
            K = np.outer(ki, kj) * erf(np.sqrt(np.maximum(rc * rc - e2, 0.0) / 2))
            K = K[K > 0]
            C = np.array([np.sum(-np.expm1(-T * K)) for T in Ts]) * di * dj
            A = 2 * np.pi * sig[i] * sig[j] * E
            T = np.exp(np.interp(np.log(A), np.log(np.maximum(C, 1e-300)), np.log(Ts)))
            out[i, j] = out[j, i] = T / (2 * np.pi * sig[i] * sig[j] * tau0)
    return out.astype(np.float32)


def box_scale(tau0, sx, sy, table):
    """The table's c at (tau0, sx, sy in box widths <= BOX_SIGMA_MAX), trilinear as the GPU's
    3D texture samples it (the twin of common.glsl box_scale)."""
    from scipy.interpolate import RegularGridInterpolator
    n_s, _, n_t = table.shape
    u = lambda s: np.clip(2 * s / (1 + 2 * s), 0, 0.8) / 0.8 * (n_s - 1)
    f = RegularGridInterpolator((np.arange(n_s), np.arange(n_s), np.arange(n_t)), table)
    v = (np.clip(np.log10(np.maximum(tau0, 1e-30)), -4, 4) + 4) / 8 * (n_t - 1)
    return f(np.stack(np.broadcast_arrays(u(sy), u(sx), v), -1))


def filter_sigma(camera, means, variance=PIXEL_VARIANCE):
    """World std dev of a pixel filter of ``variance`` px^2 at the depth of each mean."""
    r, u, f = camera.basis()
    z = np.maximum((np.asarray(means, np.float64) - np.asarray(camera.origin, np.float64)) @ f, 0.0)
    return np.sqrt(variance) * 2 * z * np.tan(np.radians(camera.fov_y_deg) / 2) / camera.height
