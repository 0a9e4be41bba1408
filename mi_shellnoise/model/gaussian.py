"""World-space Gaussians and their closed forms (docs/MODEL.md s2 and s3, paper Eq. 3).

A Gaussian is stored as a mean ``mu``, a frame matrix ``M`` (3x3, invertible, not necessarily
orthogonal: it is ``F R_g`` of an impulse, docs/MODEL.md s8), axis scales ``s = (sx, sy, sz)``
of which at most one is 0 (always the last: a sheet, the grass-blade case) and a mass ``a``:

    x = mu + M diag(s) z,  z ~ N(0, I)          Sigma = M diag(s)^2 M^T
    g(x) = a |det Q| / ((2 pi)^(3/2) sx sy sz) exp(-1/2 |diag(s)^-1 Q (x - mu)|^2),  Q = M^-1

Truncation: every Gaussian of the model is cut at Mahalanobis radius ``r_c`` (the scene's
``shell.truncation``, 3 by default), as the paper truncates its kernels. A sheet is the
flat limit of that truncated Gaussian: its in-plane density is
``a N2D(u, v) erf(sqrt((r_c^2 - u^2 - v^2) / 2))`` (u, v in sigmas), which fades to 0 at the rim. This is part of the
model, not an approximation of a renderer: a kernel has compact support, the cell grid's
neighbour rule is exact and every renderer can be exact. ``a`` stays the untruncated mass;
the truncated Gaussian carries ``a * P(chi_3 < r_c)`` (0.971 at r_c = 3).

The closed form of the line integral (docs/MODEL.md s3) is written with ``sz`` multiplied into the
terms by hand, so that a sheet (``sz = 0``) and grazing rays come out of the same code without
ever forming ``1/sz``; optical depths are capped at ``TAU_MAX`` so that a ray lying inside a
sheet gives opacity 1, never inf - inf.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.special import erf, erfc

TAU_MAX = 1e30
SQRT2 = np.sqrt(2.0)


@dataclass
class GaussianSet:
    """N world-space Gaussians; arrays are float64 unless stated."""

    mean: np.ndarray            # (N, 3)
    frame: np.ndarray           # (N, 3, 3)  M
    scale: np.ndarray           # (N, 3)     sz may be 0
    mass: np.ndarray            # (N,)
    colour: np.ndarray          # (N, 3)
    truncation: float = 3.0
    impulse: np.ndarray = field(default=None)  # (N,) int: impulse each Gaussian belongs to

    def __post_init__(self):
        n = len(self.mean)
        self.mean = np.asarray(self.mean, np.float64).reshape(n, 3)
        self.frame = np.asarray(self.frame, np.float64).reshape(n, 3, 3)
        self.scale, self.frame = canonical_scales(np.asarray(self.scale, np.float64).reshape(n, 3),
                                                  self.frame)
        self.mass = np.asarray(self.mass, np.float64).reshape(n)
        self.colour = np.asarray(self.colour, np.float64).reshape(n, 3)
        if self.impulse is None:
            self.impulse = np.arange(n)

    def __len__(self):
        return len(self.mean)

    @property
    def flat(self) -> np.ndarray:
        return self.scale[:, 2] == 0

    def inverse_frame(self) -> np.ndarray:
        return np.linalg.inv(self.frame)

    def covariance(self) -> np.ndarray:
        ms = self.frame * self.scale[:, None, :]
        return ms @ np.swapaxes(ms, 1, 2)

    def support_radius(self) -> np.ndarray:
        """Radius of a sphere around ``mean`` that holds the truncated support."""
        sv = np.linalg.svd(self.frame * self.scale[:, None, :], compute_uv=False)
        return self.truncation * sv[:, 0]

    def subset(self, idx) -> "GaussianSet":
        return GaussianSet(self.mean[idx], self.frame[idx], self.scale[idx], self.mass[idx],
                           self.colour[idx], self.truncation, self.impulse[idx])

    @staticmethod
    def concat(sets) -> "GaussianSet":
        sets = list(sets)
        if len({float(s.truncation) for s in sets}) > 1:
            raise ValueError("cannot join Gaussian sets truncated at different radii: "
                             f"{sorted({float(s.truncation) for s in sets})}")
        imp, base = [], 0          # impulse ids stay distinct across the sets
        for s in sets:
            imp.append(np.asarray(s.impulse, np.int64) + base)
            base = int(imp[-1].max()) + 1 if len(s) else base
        return GaussianSet(*(np.concatenate([getattr(s, k) for s in sets]) for k in
                             ("mean", "frame", "scale", "mass", "colour")),
                           sets[0].truncation if sets else 3.0,
                           np.concatenate(imp) if imp else None)

    def transformed(self, matrix) -> "GaussianSet":
        """The set under the affine map x -> L x + b (``matrix``: 4x4 or 3x4, float64): means
        mapped, covariances L Sigma L^T (new frames and sigmas by SVD of L M S, sheets stay
        sheets), masses times |det L| (the same material over the mapped volume, as the
        model's kernel scale ``K_j(x) = k(F_j^-1 (x - p_j))``), colours kept."""
        Mx = np.asarray(matrix, np.float64)
        L, b = Mx[:3, :3], Mx[:3, 3]
        det = float(np.linalg.det(L))
        if not np.isfinite(det) or abs(det) < 1e-300:
            raise ValueError("to_world: the transform must be invertible")
        A = np.einsum("ij,njk->nik", L, self.frame * self.scale[:, None, :])
        U, D, _ = np.linalg.svd(A)          # descending: a sheet's 0 stays the last axis
        D = np.where(D <= 1e-14 * np.maximum(D[:, :1], 1e-300), 0.0, D)
        D = np.where(self.flat[:, None] & (np.arange(3) == 2), 0.0, D)
        U[:, :, 2] *= np.sign(np.linalg.det(U))[:, None]     # proper rotations
        return GaussianSet(self.mean @ L.T + b, U, D, self.mass * abs(det), self.colour.copy(),
                           self.truncation, self.impulse)

    @staticmethod
    def from_covariance(mean, cov, mass, colour, truncation=3.0, impulse=None,
                        flat=None) -> "GaussianSet":
        """Explicit Gaussians from covariances (import path): eigen-decompose in float64.

        ``flat`` (N,) bool marks sheets (their smallest eigenvalue becomes exactly 0; it must
        be a rounding error, below 1e-10 of the largest); without it, an eigenvalue within
        1e-14 (relative) of 0 makes a sheet."""
        cov = np.asarray(cov, np.float64)
        w, v = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, 1, 2)))
        w, v = w[:, ::-1], v[:, :, ::-1]                    # largest first, flat axis last
        big = np.maximum(w[:, :1], 1e-300)
        if np.any(w[:, 2] < -1e-10 * big[:, 0]):
            raise ValueError("covariances must be positive semi-definite")
        if flat is not None:
            flat = np.asarray(flat, bool).reshape(len(w))
            if np.any(flat & (np.abs(w[:, 2]) > 1e-10 * big[:, 0])):
                raise ValueError("flat: a Gaussian marked flat has a covariance of full rank")
            w[flat, 2] = 0.0
        # numerically flat -> exact sheet: an eigenvalue within rounding (1e-14 relative) of 0
        w = np.where(w <= 1e-14 * big, 0.0, w)
        s = np.sqrt(np.clip(w, 0, None))
        return GaussianSet(mean, v, s, mass, colour, truncation, impulse)


def canonical_scales(scale, frame):
    """Move a zero scale to the last axis (permuting frame columns alike); reject lines."""
    zero = scale == 0
    if np.any(zero.sum(1) > 1):
        raise ValueError("a Gaussian may have at most one scale equal to 0 (a sheet); "
                         "two zero scales make a line, which no ray can hit")
    rows = np.nonzero(zero[:, 0] | zero[:, 1])[0]
    if len(rows):
        scale, frame = scale.copy(), frame.copy()
        for ax in (0, 1):
            r = rows[zero[rows, ax]]
            perm = [0, 1, 2]
            perm[ax], perm[2] = 2, ax
            scale[r] = scale[r][:, perm]
            frame[r] = frame[r][:, :, perm]
    return scale, frame


# --------------------------------------------------------------------------- point values

def density(gs: GaussianSet, x) -> np.ndarray:
    """Per-point, per-Gaussian extinction g_i(x) (P, N); sheets are distributions: 0 here."""
    x = np.asarray(x, np.float64).reshape(-1, 3)
    q = np.einsum("nij,pnj->pni", gs.inverse_frame(), x[:, None, :] - gs.mean[None])
    vol = ~gs.flat
    s = np.where(vol[:, None], gs.scale, 1.0)
    r2 = np.sum((q / s) ** 2, axis=-1)
    norm = gs.mass * np.abs(np.linalg.det(gs.inverse_frame())) / ((2 * np.pi) ** 1.5 * np.prod(s, 1))
    g = norm * np.exp(-0.5 * r2)
    return np.where((r2 < gs.truncation ** 2) & vol, g, 0.0)


def n_a(gs: GaussianSet, x) -> np.ndarray:
    """Extinction of the noise at points (Eq. 2); the impulse weights are in the masses."""
    return density(gs, x).sum(-1)


def n_rgb(gs: GaussianSet, x) -> np.ndarray:
    """Extinction-weighted mean colour at points (docs/MODEL.md s2); 0 where n_a = 0."""
    g = density(gs, x)
    tot = g.sum(-1, keepdims=True)
    return np.where(tot > 0, (g @ gs.colour) / np.where(tot > 0, tot, 1.0), 0.0)


# --------------------------------------------------------------------------- along a ray

@dataclass
class RayGaussians:
    """Each Gaussian seen along one ray o + t d (|d| = 1): the closed form's parameters.

    Along the ray a truncated Gaussian is a 1D Gaussian of centre ``t_c``, width ``sigma``
    (0 for sheets), half-width of support ``sigma * w`` and line mass ``line`` (the optical
    depth of the whole untruncated line); ``w`` is 0 where the ray misses the support.
    """

    t_c: np.ndarray
    sigma: np.ndarray
    w: np.ndarray
    line: np.ndarray

    def u(self, t):
        """Clamped erf argument (t - t_c) / (sigma sqrt 2) in [-w/sqrt2, w/sqrt2]."""
        t = np.asarray(t, np.float64)
        dt = t - self.t_c
        with np.errstate(divide="ignore", invalid="ignore"):
            # a sheet (sigma 0) is a step at t_c: intervals are half-open, (t0, t1] counts it
            u = np.where(self.sigma > 0,
                         dt / (np.where(self.sigma > 0, self.sigma, 1.0) * SQRT2),
                         np.where(dt >= 0, np.inf, -np.inf))
        lim = self.w / SQRT2
        return np.clip(u, -lim, lim)

    def optical_depth(self, t0, t1) -> np.ndarray:
        """tau_i(t0, t1) for t0 <= t1 (broadcasts against the Gaussians)."""
        return np.minimum(0.5 * self.line * erf_diff(self.u(t0), self.u(t1)), TAU_MAX)

    def extinction(self, t) -> np.ndarray:
        """g_i(o + t d) of volumetric Gaussians (sheets: 0, they are jumps of ``optical_depth``)."""
        dt = np.asarray(t, np.float64) - self.t_c
        sig = np.where(self.sigma > 0, self.sigma, 1.0)
        inside = (self.sigma > 0) & (np.abs(dt) < self.sigma * self.w)
        val = self.line / (np.sqrt(2 * np.pi) * sig) * np.exp(-0.5 * (dt / sig) ** 2)
        return np.where(inside, val, 0.0)


def erf_diff(u0, u1):
    """erf(u1) - erf(u0) without cancellation in the tails (u0 <= u1)."""
    u0, u1 = np.broadcast_arrays(np.asarray(u0, np.float64), np.asarray(u1, np.float64))
    pos, neg = u0 >= 0, u1 <= 0
    return np.where(pos, erfc(u0) - erfc(u1),
                    np.where(neg, erfc(-u1) - erfc(-u0), erf(u1) - erf(u0)))


def along_ray(gs: GaussianSet, o, d) -> RayGaussians:
    """The closed form of docs/MODEL.md s3 for one ray, stable for sheets and grazing rays."""
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    d = d / np.linalg.norm(d)
    Q = gs.inverse_frame()
    qo = np.einsum("nij,nj->ni", Q, o[None] - gs.mean)
    qd = Q @ d
    sx, sy, sz = gs.scale.T
    detq = np.abs(np.linalg.det(Q))
    # szd = sz |d'|;  cs = sz (o' x d');  sod = sz^2 (o'.d')   (o', d': whitened ray)
    szd = np.sqrt(sz ** 2 * ((qd[:, 0] / sx) ** 2 + (qd[:, 1] / sy) ** 2) + qd[:, 2] ** 2)
    cs2 = (((qo[:, 1] * qd[:, 2] - qo[:, 2] * qd[:, 1]) / sy) ** 2
           + ((qo[:, 2] * qd[:, 0] - qo[:, 0] * qd[:, 2]) / sx) ** 2
           + (sz * (qo[:, 0] * qd[:, 1] - qo[:, 1] * qd[:, 0]) / (sx * sy)) ** 2)
    sod = sz ** 2 * (qo[:, 0] * qd[:, 0] / sx ** 2 + qo[:, 1] * qd[:, 1] / sy ** 2) + qo[:, 2] * qd[:, 2]
    ok = szd > 0
    szd_safe = np.where(ok, szd, 1.0)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        e2 = np.where(ok, cs2 / szd_safe ** 2, np.inf)              # Mahalanobis^2 of the ray
        t_c = np.where(ok, -sod / szd_safe ** 2, 0.0)
        if not np.all(ok):
            # a ray parallel to a sheet: it misses unless it lies in the sheet's plane and
            # passes through the disc; then the optical depth is infinite (capped) from the
            # ray's closest approach to the centre on
            a2 = (qd[:, 0] / sx) ** 2 + (qd[:, 1] / sy) ** 2
            a2s = np.where(a2 > 0, a2, 1.0)
            cr = (qo[:, 0] * qd[:, 1] - qo[:, 1] * qd[:, 0]) / (sx * sy)
            in_plane = ~ok & (qo[:, 2] == 0) & (a2 > 0)
            e2 = np.where(in_plane, cr ** 2 / a2s, e2)
            t_c = np.where(in_plane, -(qo[:, 0] * qd[:, 0] / sx ** 2
                                       + qo[:, 1] * qd[:, 1] / sy ** 2) / a2s, t_c)
        sigma = np.where(ok, sz / szd_safe, 0.0)
        rc2 = gs.truncation ** 2
        hit = e2 < rc2
        w = np.sqrt(np.where(hit, rc2 - e2, 0.0))
        line = np.where(ok, gs.mass * detq * np.exp(-0.5 * np.where(hit, e2, 0.0))
                        / (2 * np.pi * sx * sy * szd_safe), TAU_MAX)
    line = np.where(hit, np.minimum(line, TAU_MAX), 0.0)
    return RayGaussians(t_c, sigma, w, line)


def optical_depth(gs: GaussianSet, o, d, t0, t1) -> np.ndarray:
    """Per-Gaussian optical depth of the truncated Gaussians over [t0, t1] of o + t d."""
    return along_ray(gs, o, d).optical_depth(t0, t1)
