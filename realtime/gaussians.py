"""GaussianSet -> the GPU's Gaussian records (``Gauss`` in shaders/common.glsl).

Each Gaussian is stored with an orthonormal frame: the SVD of ``M diag(s)`` (float64, here)
gives Sigma = R diag(s')^2 R^T with R orthonormal, so that the shaders' whitening and the EWA
dilation ``s' -> sqrt(s'^2 + sigma^2)`` are exact per axis. A sheet keeps an exact 0 scale
(its normal is the frame's last column). Record (20 float32):

    mean.xyz, mass | R[:,0], s0 | R[:,1], s1 | R[:,2], s2 | colour.rgb, flat

Kernels are ``group`` consecutive Gaussians: a ShellNoise's Gaussians come grouped by impulse
(``GaussianSet.impulse``); an explicit set whose impulses are not equal-sized consecutive runs
is drawn one Gaussian per kernel.
"""
from __future__ import annotations

import numpy as np

RECORD = 20          # float32 per Gaussian (5 vec4)


def orthonormal_frames(gs):
    """(R (N,3,3) orthonormal, s (N,3) >= 0) with R diag(s)^2 R^T = M diag(gs.scale)^2 M^T."""
    A = gs.frame * gs.scale[:, None, :]
    U, S, _ = np.linalg.svd(A)
    flat = gs.flat
    S[flat, 2] = 0.0                                  # a sheet stays exactly flat
    det = np.linalg.det(U)
    U[det < 0, :, 2] *= -1                            # right-handed (cosmetic)
    return U, S


def group_size(gs) -> int:
    """Gaussians per kernel: G when gs.impulse is repeat(arange(M), G), else 1."""
    imp = np.asarray(gs.impulse)
    n = len(imp)
    if n == 0:
        return 1
    counts = np.bincount(imp - imp.min()) if imp.min() >= 0 else None
    if counts is None or len(counts) == 0:
        return 1
    G = int(counts[0])
    if 1 <= G <= 8 and n % G == 0 and np.array_equal(imp, np.repeat(np.arange(n // G) + imp.min(), G)):
        return G
    return 1


def pack(gs, anchor=None) -> np.ndarray:
    """(N, 20) float32 records of the GaussianSet, means relative to ``anchor`` (float64
    subtraction before the cast; default the world origin)."""
    R, s = orthonormal_frames(gs)
    rec = np.zeros((len(gs), 5, 4), np.float64)
    rec[:, 0, :3] = gs.mean - (0.0 if anchor is None else np.asarray(anchor, np.float64))
    rec[:, 0, 3] = gs.mass
    for i in range(3):
        rec[:, 1 + i, :3], rec[:, 1 + i, 3] = R[:, :, i], s[:, i]
    rec[:, 4, :3], rec[:, 4, 3] = gs.colour, gs.flat
    return rec.reshape(-1, RECORD).astype(np.float32)


def unpack_means(records: np.ndarray):
    """(means (N,3), support radius at r_c = 1 (N,)) from records (for grids and bounds)."""
    r = records.reshape(-1, 5, 4)
    return r[:, 0, :3].astype(np.float64), np.max(r[:, 1:4, 3], axis=1).astype(np.float64)
