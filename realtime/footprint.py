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
   A sheet seen edge-on has P = 0, so A = 0: no coverage (its truncated line integral stays
   finite; in the limit it is a line of zero width). Truncation at r_c is left out of A
   (0.3 % of the mass at r_c = 3).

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


def filter_sigma(camera, means, variance=PIXEL_VARIANCE):
    """World std dev of a pixel filter of ``variance`` px^2 at the depth of each mean."""
    r, u, f = camera.basis()
    z = np.maximum((np.asarray(means, np.float64) - np.asarray(camera.origin, np.float64)) @ f, 0.0)
    return np.sqrt(variance) * 2 * z * np.tan(np.radians(camera.fov_y_deg) / 2) / camera.height
