"""Voxelization of the kernels for Mitsuba's own ``heterogeneous`` medium (the baseline of a
Mitsuba user who bakes the noise into a ``gridvolume``).

Volumetric Gaussians: n_a and n_rgb sampled at the voxel centres (``Tracer.noise_at``, on the
device), which is what ``gridvolume``'s trilinear lookup interpolates. Sheets have no point
value: each sheet's truncated mass is splatted into the voxels by Monte Carlo, with samples
drawn on its plane from the sheet itself (the flat limit of the truncated Gaussian,
docs/MODEL.md s2: a 3D normal sample inside radius r_c, projected on the plane), about 4 per
voxel face (two largest voxel sides) of its support (8 to 1024), so a voxel holds the sheet's
mass inside it over its volume. Memory: res^3 x (1 + 3) float32.
"""
from __future__ import annotations

import numpy as np
from scipy.stats import chi

from ..model.gaussian import GaussianSet


def bounds(gs: GaussianSet, pad: float = 1e-3):
    half = gs.truncation * np.sqrt(np.maximum(np.einsum("nii->ni", gs.covariance()), 0))
    lo, hi = (gs.mean - half).min(0), (gs.mean + half).max(0)
    ext = np.maximum(hi - lo, 1e-9)
    return lo - pad * ext, hi + pad * ext


def voxelize(gs: GaussianSet, res: int = 256, seed: int = 0):
    """(sigma_t (res,res,res) float32 [z, y, x], colour (res,res,res,3), lo, hi)."""
    import drjit as dr
    import mitsuba as mi
    from .data import build_tracer
    lo, hi = bounds(gs)
    vox = (hi - lo) / res
    sigma = np.zeros(res ** 3)
    csum = np.zeros((res ** 3, 3))
    vol = ~gs.flat
    if np.any(vol):
        tr = build_tracer(gs.subset(np.nonzero(vol)[0]))
        i = np.arange(res, dtype=np.float64)
        for z in range(0, res, 16):                       # slabs of 16 z-slices
            zz, yy, xx = np.meshgrid(i[z:z + 16], i, i, indexing="ij")
            p = lo + (np.stack([xx, yy, zz], -1).reshape(-1, 3) + 0.5) * vox
            na, rgb = tr.noise_at(mi.Point3f(*p.T.astype(np.float32)))
            dr.eval(na, rgb)
            sl = slice(z * res * res, min(z + 16, res) * res * res)
            sigma[sl] = np.array(na)
            csum[sl] = np.array(rgb).T * np.array(na)[:, None]
    flat = np.nonzero(gs.flat)[0]
    if len(flat):
        _splat_sheets(gs.subset(flat), lo, vox, res, sigma, csum, seed)
    colour = np.where(sigma[:, None] > 0, csum / np.where(sigma > 0, sigma, 1)[:, None], 0)
    return (sigma.reshape(res, res, res).astype(np.float32),
            colour.reshape(res, res, res, 3).astype(np.float32), lo, hi)


def _splat_sheets(gs, lo, vox, res, sigma, csum, seed, budget=1 << 22):
    rng = np.random.default_rng(seed)
    rc = gs.truncation
    area = (2 * rc) ** 2 * gs.scale[:, 0] * gs.scale[:, 1] * np.linalg.norm(
        gs.frame[:, :, 0], axis=1) * np.linalg.norm(gs.frame[:, :, 1], axis=1)
    v = np.sort(vox)
    K = np.clip(np.ceil(4 * area / (v[1] * v[2])), 8, 1024).astype(np.int64)
    keep = chi.cdf(rc, 3)            # the truncated Gaussian's share of the mass
    order = np.argsort(K)
    start = 0
    while start < len(order):                             # chunks of ~budget samples
        cum = np.cumsum(K[order[start:]])
        stop = start + max(1, int(np.searchsorted(cum, budget)))
        idx = order[start:stop]
        start = stop
        g = np.repeat(idx, K[idx])
        z = rng.normal(size=(len(g), 3))
        for _ in range(30):                               # truncate at r_c in 3D, then flatten
            bad = np.sum(z * z, -1) >= rc ** 2
            if not bad.any():
                break
            z[bad] = rng.normal(size=(int(bad.sum()), 3))
        z = z[:, :2]
        ms = gs.frame[g][:, :, :2] * gs.scale[g][:, None, :2]
        x = gs.mean[g] + np.einsum("nij,nj->ni", ms, z)
        ijk = np.clip(((x - lo) / vox).astype(np.int64), 0, res - 1)
        lin = (ijk[:, 2] * res + ijk[:, 1]) * res + ijk[:, 0]
        m = gs.mass[g] * keep / K[g] / np.prod(vox)
        sigma += np.bincount(lin, m, res ** 3)
        for c in range(3):
            csum[:, c] += np.bincount(lin, m * gs.colour[g, c], res ** 3)


def heterogeneous_dict(sigma, colour, lo, hi, albedo=(0.8, 0.8, 0.8), phase=None) -> dict:
    """``mi.load_dict`` entry of a ``heterogeneous`` medium of the voxel grids."""
    import mitsuba as mi
    T = mi.ScalarTransform4f().translate(list(map(float, lo))) @ \
        mi.ScalarTransform4f().scale(list(map(float, np.asarray(hi) - np.asarray(lo))))
    alb = np.clip(colour * np.asarray(albedo, np.float32), 0, 1).astype(np.float32)
    return {"type": "heterogeneous", "scale": 1.0,
            "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(sigma[..., None]),
                        "to_world": T},
            "albedo": {"type": "gridvolume", "grid": mi.VolumeGrid(alb), "to_world": T},
            "phase": phase or {"type": "isotropic"}}


def nbytes(res: int) -> int:
    return res ** 3 * 4 * 4
