"""Export of the kernels to Mitsuba's ``ellipsoids`` shape, for Mitsuba's own
``volprim_rf_basic`` integrator: the baseline a Mitsuba user reaches for.

Each Gaussian becomes one ellipsoid: centre = mean, scales = the standard deviations along
the principal axes of Sigma = M diag(s)^2 M^T (float64 eigen-decomposition), rotation as a
quaternion (x, y, z, w), ``extent`` = the model's truncation r_c. What cannot be carried over
exactly, and what we chose:

* opacity: ``volprim_rf_basic`` takes alpha = opacity * exp(-e^2 / 2) at the ray's peak
  (e: Mahalanobis distance of the ray to the centre), one primitive at a time, in hit order of
  the ellipsoid shells. We set opacity = 1 - exp(-tau_c(d)), tau_c(d) the exact optical depth
  of the ray through the centre in direction d (from ``view_from`` to the centre when given,
  else along the Gaussian's thinnest axis): exact for that one ray, approximate elsewhere.
* sheets (sz = 0): Mitsuba's ellipsoid needs sz > 0: sz = ``SHEET_THICKNESS`` x sx.
* colour: degree-0 spherical harmonics with ``srgb_primitives = False``:
  emission = sh0 * Y00 + 0.5, so sh0 = (c - 0.5) / Y00 (linear colour c).
* the integrator stops at 256 hits and once the throughput drops below 0.01, and adds no
  background (``Renderer`` composites it with a second, white render: bg * (1 - alpha)).
"""
from __future__ import annotations

import mitsuba as mi
import numpy as np

from ..model.gaussian import GaussianSet
from .gaussian import records_numpy

Y00 = 0.28209479177387814
SHEET_THICKNESS = 0.02


def principal_axes(gs: GaussianSet):
    """(scales (N, 3), rotations (N, 3, 3) with det +1) of the covariances."""
    w, v = np.linalg.eigh(gs.covariance())
    w, v = w[:, ::-1], v[:, :, ::-1]
    s = np.sqrt(np.clip(w, 0.0, None))
    s[:, 2] = np.maximum(s[:, 2], SHEET_THICKNESS * s[:, 0])
    v[np.linalg.det(v) < 0, :, 2] *= -1
    return s, v


def matrix_to_quat(R):
    """Rotation matrices (N, 3, 3) -> unit quaternions (N, 4) as (x, y, z, w)."""
    tr = np.trace(R, axis1=1, axis2=2)
    q = np.zeros((len(R), 4))
    m = [R[:, i, j] for i in range(3) for j in range(3)]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = m
    cases = np.argmax(np.stack([tr, r00, r11, r22], -1), -1)
    for c in range(4):
        k = cases == c
        if not np.any(k):
            continue
        if c == 0:
            s = np.sqrt(1.0 + tr[k]) * 2
            q[k] = np.stack([(r21 - r12)[k] / s, (r02 - r20)[k] / s, (r10 - r01)[k] / s, 0.25 * s], -1)
        elif c == 1:
            s = np.sqrt(1.0 + r00[k] - r11[k] - r22[k]) * 2
            q[k] = np.stack([0.25 * s, (r01 + r10)[k] / s, (r02 + r20)[k] / s, (r21 - r12)[k] / s], -1)
        elif c == 2:
            s = np.sqrt(1.0 + r11[k] - r00[k] - r22[k]) * 2
            q[k] = np.stack([(r01 + r10)[k] / s, 0.25 * s, (r12 + r21)[k] / s, (r02 - r20)[k] / s], -1)
        else:
            s = np.sqrt(1.0 + r22[k] - r00[k] - r11[k]) * 2
            q[k] = np.stack([(r02 + r20)[k] / s, (r12 + r21)[k] / s, 0.25 * s, (r10 - r01)[k] / s], -1)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def centre_optical_depth(gs: GaussianSet, d) -> np.ndarray:
    """Exact optical depth of the ray through each centre along unit directions d (N, 3)."""
    r = records_numpy(gs, np.zeros(3))
    W = r["W"].astype(np.float64).reshape(-1, 3, 3)
    wd = np.einsum("nij,nj->ni", W, d)
    sz = gs.scale[:, 2]
    szd = np.sqrt(sz ** 2 * (wd[:, 0] ** 2 + wd[:, 1] ** 2) + wd[:, 2] ** 2)
    from scipy.special import erf
    pref = gs.mass * np.abs(np.linalg.det(gs.inverse_frame())) / (2 * np.pi * gs.scale[:, 0]
                                                                   * gs.scale[:, 1])
    return pref / np.maximum(szd, 1e-30) * erf(gs.truncation / np.sqrt(2))


def ellipsoids_arrays(gs: GaussianSet, view_from=None, white: bool = False) -> dict:
    """numpy arrays of the export (see module docstring)."""
    s, R = principal_axes(gs)
    if view_from is not None:
        d = gs.mean - np.asarray(view_from, np.float64)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    else:
        d = R[:, :, 2]
    tau = centre_optical_depth(gs, d)
    colour = np.ones_like(gs.colour) if white else gs.colour
    return {"centers": gs.mean, "scales": s, "quaternions": matrix_to_quat(R),
            "opacities": -np.expm1(-np.minimum(tau, 80.0))[:, None],
            "sh_coeffs": (colour - 0.5) / Y00}


def ellipsoids_dict(gs: GaussianSet, view_from=None, white: bool = False) -> dict:
    """``mi.load_dict`` entry of an ``ellipsoids`` shape holding the kernels."""
    a = ellipsoids_arrays(gs, view_from, white)
    T = lambda x: mi.TensorXf(np.ascontiguousarray(x, np.float32))  # noqa: E731
    return {"type": "ellipsoids", "extent": float(gs.truncation),
            "centers": T(a["centers"]), "scales": T(a["scales"]),
            "quaternions": T(a["quaternions"]), "opacities": T(a["opacities"]),
            "sh_coeffs": T(a["sh_coeffs"])}


def bytes_per_kernel() -> int:
    """Float32 storage per ellipsoid: 10 (centre, scale, quaternion) + opacity + 3 SH."""
    return 4 * 14
