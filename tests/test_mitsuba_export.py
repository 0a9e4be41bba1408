"""The Mitsuba baselines' exports: ``ellipsoids`` (for volprim_rf_basic) and the voxel grids
(for ``heterogeneous``) against the model."""
import numpy as np
import pytest
from scipy.stats import chi

import mi_shellnoise.mitsuba  # noqa: F401  (points Dr.Jit at a usable libLLVM first)
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")

from mi_shellnoise.camera import Camera  # noqa: E402
from mi_shellnoise.model import gaussian as G  # noqa: E402
from mi_shellnoise.model.kernel import euler_xyz_deg  # noqa: E402
from mi_shellnoise.mitsuba import ellipsoids as E  # noqa: E402
from mi_shellnoise.mitsuba import voxels as V  # noqa: E402


def _set(n=40, seed=0, sheets=True):
    rng = np.random.default_rng(seed)
    s = rng.uniform(0.05, 0.2, (n, 3))
    if sheets:
        s[::4, 2] = 0.0
    return G.GaussianSet(rng.uniform(-0.5, 0.5, (n, 3)), euler_xyz_deg(rng.uniform(-180, 180, (n, 3))),
                         s, rng.uniform(0.1, 1.0, n), rng.uniform(0, 1, (n, 3)), truncation=2.5)


def _quat_to_matrix(q):
    x, y, z, w = q.T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                     np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                     np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def test_principal_axes_and_quaternions_rebuild_the_covariance():
    gs = _set()
    s, R = E.principal_axes(gs)
    assert np.allclose(np.linalg.det(R), 1.0)
    vol = ~gs.flat
    cov = R * s[:, None, :] ** 2 @ np.swapaxes(R, 1, 2)
    assert np.allclose(cov[vol], gs.covariance()[vol], atol=1e-12)
    assert np.allclose(s[gs.flat, 2], E.SHEET_THICKNESS * s[gs.flat, 0])
    # every branch of the quaternion conversion, including half turns
    Rs = np.concatenate([R, euler_xyz_deg([[180, 0, 0], [0, 180, 0], [0, 0, 180], [179.9, 0.1, 0]])])
    assert np.allclose(_quat_to_matrix(E.matrix_to_quat(Rs)), Rs, atol=1e-12)


def test_centre_opacity_is_the_exact_depth_through_the_centre():
    gs = _set(seed=1)
    eye = np.array([0.3, -0.2, 4.0])
    a = E.ellipsoids_arrays(gs, view_from=eye)
    for i in range(len(gs)):
        d = gs.mean[i] - eye
        tau = G.optical_depth(gs.subset([i]), eye, d, 0.0, 1e3)[0]
        assert a["opacities"][i, 0] == pytest.approx(-np.expm1(-min(tau, 80.0)), rel=1e-6)  # float32
    assert np.allclose(a["sh_coeffs"] * E.Y00 + 0.5, gs.colour)    # emission = the colour


def test_volprim_renders_the_centre_opacity():
    """One exported Gaussian seen by Mitsuba's volprim_rf_basic: the pixel on its centre has
    alpha = 1 - exp(-tau_c), the depth the export makes exact for that ray."""
    from mi_shellnoise.mitsuba.reference import Reference
    from mi_shellnoise import scene as S
    gs = G.GaussianSet([[0.0, 0.0, 0.0]], euler_xyz_deg([[20, 30, 0]]), [[0.4, 0.3, 0.2]],
                       [0.05], [[0.9, 0.6, 0.3]], truncation=3.0)
    sc = S.from_dict({"impulse": [{"position": [0, 0, 0]}],
                      "kernels": {"k": [{"scales": [1, 1, 1]}]},
                      "camera": {"origin": [0.0, 0.0, 3.0], "target": [0, 0, 0], "fov_y": 2.0,
                                 "resolution": [5, 5]}})
    img = Reference(sc, "volprim", gaussians=gs).render(16, 0)
    tau = G.optical_depth(gs, np.array([0, 0, 3.0]), np.array([0, 0, -1.0]), 0, 10)[0]
    want = -np.expm1(-tau) * gs.colour[0]
    assert 0.05 < -np.expm1(-tau) < 0.95
    assert np.allclose(img[2, 2], want, rtol=0.02), (img[2, 2], want)


def test_voxels_hold_the_point_values_and_the_sheets_mass():
    gs = _set(n=24, seed=2)
    res = 24
    vol = gs.subset(np.nonzero(~gs.flat)[0])
    sigma, colour, lo, hi = V.voxelize(vol, res, seed=1)
    half = vol.truncation * np.sqrt(np.einsum("nii->ni", vol.covariance()))
    assert np.all(lo <= (vol.mean - half).min(0)) and np.all(hi >= (vol.mean + half).max(0))
    vox = (hi - lo) / res
    # volumetric Gaussians: n_a and n_rgb at the voxel centres (float32 on the device)
    i, j, k = np.random.default_rng(3).integers(0, res, (3, 400))
    p = lo + (np.stack([i, j, k], -1) + 0.5) * vox                # x = i, y = j, z = k
    na, rgb = G.n_a(vol, p), G.n_rgb(vol, p)
    assert (na > 0).mean() > 0.3
    assert np.allclose(sigma[k, j, i], na, rtol=1e-3, atol=1e-4 * na.max())
    ok = na > 1e-3 * na.max()
    assert np.allclose(colour[k, j, i][ok], rgb[ok], atol=1e-3)
    # sheets: their truncated mass a P(chi_3 < r_c) (the flat limit), all of it in the grid
    flat = gs.subset(np.nonzero(gs.flat)[0])
    fs, fc, flo, fhi = V.voxelize(flat, res, seed=1)
    total = fs.astype(np.float64).sum() * np.prod((fhi - flo) / res)
    assert total == pytest.approx(flat.mass.sum() * chi.cdf(gs.truncation, 3), rel=1e-5)
    assert np.all(np.isfinite(fc)) and fc.min() >= 0
