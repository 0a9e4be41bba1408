"""The float64 oracle: emission-absorption radiance of a ray (paper Eq. 5-6, docs/MODEL.md s10).

    L = integral_t0^t1 sum_i c_i g_i(x(s)) exp(-A(s)) ds + L_bg exp(-A(t1)),
    A(s) = sum_i tau_i(t0, s)                   (closed form, gaussian.RayGaussians)

Transmittance is exact (closed form). The emission integral is split at every Gaussian's
truncation boundaries and at ``SUBDIV`` equal steps of its support, and each piece is
integrated by ``ORDER``-point Gauss-Legendre quadrature; a sheet (sz = 0) is a jump of A and
contributes exactly c_i exp(-A(t-)) (1 - exp(-tau_i)). Stated tolerance: the quadrature's
relative error is below 1e-9 of the emitted radiance (tests check it against closed-form
cases and against a run with twice the subdivision). Slow by design: O(N^2) per ray.
"""
from __future__ import annotations

import numpy as np

from .gaussian import GaussianSet, along_ray

SUBDIV = 12
ORDER = 12
TOLERANCE = 1e-9
_X, _W = np.polynomial.legendre.leggauss(ORDER)


def ray_radiance(gs: GaussianSet, o, d, t0=0.0, t1=np.inf, background=(0.0, 0.0, 0.0),
                 subdiv: int = SUBDIV):
    """(rgb radiance, transmittance) of one ray o + t d, t in [t0, t1] (|d| normalised)."""
    bg = np.asarray(background, np.float64)
    rg = along_ray(gs, o, d)
    lo, hi = rg.t_c - rg.sigma * rg.w, rg.t_c + rg.sigma * rg.w
    keep = (rg.line > 0) & (hi > t0) & (lo < t1)
    if not np.any(keep):
        return bg.copy(), 1.0
    rg = type(rg)(*(getattr(rg, k)[keep] for k in ("t_c", "sigma", "w", "line")))
    col = gs.colour[keep]
    lo, hi = np.maximum(lo[keep], t0), np.minimum(hi[keep], t1)
    flat = rg.sigma == 0

    def depth(t):  # A(t) for an array of t
        return rg.optical_depth(t0, np.asarray(t)[..., None]).sum(-1)

    # breakpoints: supports cut in `subdiv` pieces, sheets' crossings, the ends
    vol = ~flat
    steps = np.linspace(0, 1, subdiv + 1)
    bp = [lo[vol, None] + (hi - lo)[vol, None] * steps[None], rg.t_c[flat, None]]
    bp = np.unique(np.clip(np.concatenate([b.ravel() for b in bp] + [[t0, min(t1, hi.max())]]),
                           t0, t1))
    L = np.zeros(3)
    if np.any(vol):
        a, b = bp[:-1], bp[1:]
        mid, half = 0.5 * (a + b), 0.5 * (b - a)
        ts = mid[:, None] + half[:, None] * _X[None]             # (pieces, ORDER)
        g = rg.extinction(ts[..., None])[..., vol]               # (pieces, ORDER, nvol)
        em = (g @ col[vol]) * np.exp(-depth(ts))[..., None]      # (pieces, ORDER, 3)
        L += np.einsum("po,poc->c", half[:, None] * _W[None], em)
    for i in np.nonzero(flat)[0]:
        tc = rg.t_c[i]
        if t0 < tc < t1:
            others = rg.optical_depth(t0, tc)
            others[i] = 0.0
            L += col[i] * np.exp(-others.sum()) * -np.expm1(-rg.optical_depth(t0, t1)[i])
    T = float(np.exp(-depth(np.array(t1))))
    return L + bg * T, T


def render(gs: GaussianSet, camera, background=(0.0, 0.0, 0.0), pixels=None, spp_grid: int = 1):
    """Oracle image (H, W, 3) through pixel centres (or a ``spp_grid``^2 box-filtered grid).

    ``pixels``: optional (K, 2) integer (i, j) list; then returns (K, 3). Slow: for tests.
    """
    H, W = camera.height, camera.width
    ij = np.asarray(pixels) if pixels is not None else \
        np.stack(np.meshgrid(np.arange(W), np.arange(H)), -1).reshape(-1, 2)
    offs = (np.arange(spp_grid) + 0.5) / spp_grid
    o = np.asarray(camera.origin, np.float64)
    out = np.zeros((len(ij), 3))
    for k, (i, j) in enumerate(ij):
        acc = np.zeros(3)
        for dy in offs:
            for dx in offs:
                d = camera.ray_directions(np.array(i + dx), np.array(j + dy))
                acc += ray_radiance(gs, o, d, background=background)[0]
        out[k] = acc / spp_grid ** 2
    return out if pixels is not None else out.reshape(H, W, 3)
