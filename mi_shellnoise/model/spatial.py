"""n_a and n_rgb at many points for large Gaussian sets: the oracle's point values (gaussian.py)
restricted to the Gaussians whose truncated support can reach each point (a k-d tree over the
means, searched at the largest support radius). Exact: truncation makes the rest zero."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .gaussian import GaussianSet, density


def point_values(gs: GaussianSet, x, chunk: int = 4096):
    """(n_a (P,), n_rgb (P, 3)) at points x (P, 3), float64."""
    x = np.asarray(x, np.float64).reshape(-1, 3)
    na, rgb = np.zeros(len(x)), np.zeros((len(x), 3))
    if len(gs) == 0:
        return na, rgb
    tree = cKDTree(gs.mean)
    rad = gs.support_radius()
    rmax = float(rad.max())
    for a in range(0, len(x), chunk):
        pts = x[a:a + chunk]
        lists = tree.query_ball_point(pts, rmax)
        for k, idx in enumerate(lists):
            if idx:
                idx = np.asarray(idx)
                g = density(gs.subset(idx), pts[k])[0]
                na[a + k] = g.sum()
                if na[a + k] > 0:
                    rgb[a + k] = g @ gs.colour[idx] / na[a + k]
    return na, rgb


def slice_image(gs: GaussianSet, centre, axis_u, axis_v, size, resolution=(256, 256),
                sheet_thickness: float | None = None):
    """n_a and n_rgb on a square slice: centre + s axis_u + t axis_v, s, t in [-size/2, size/2]
    (row 0 at t = +size/2). Returns (n_a (H, W), n_rgb (H, W, 3)).

    Sheets have no point values (they are surface densities); with ``sheet_thickness`` they are
    drawn as Gaussians of that thickness and the same mass (a visualization, not the model)."""
    W, H = resolution
    if sheet_thickness and np.any(gs.flat):
        gs = gs.subset(np.arange(len(gs)))
        gs.scale[gs.flat, 2] = sheet_thickness
    s = (np.arange(W) + 0.5) / W - 0.5
    t = 0.5 - (np.arange(H) + 0.5) / H
    S, Tt = np.meshgrid(s * size, t * size)
    pts = (np.asarray(centre, float)[None, None] + S[..., None] * np.asarray(axis_u, float)
           + Tt[..., None] * np.asarray(axis_v, float))
    na, rgb = point_values(gs, pts.reshape(-1, 3))
    return na.reshape(H, W), rgb.reshape(H, W, 3)
