"""The float64 oracle (Eq. 5) against closed forms and its own refinement."""
import numpy as np
import pytest

from mi_shellnoise.camera import Camera
from mi_shellnoise.model import gaussian as G, oracle


def one(scale, mass=2.0, colour=(0.3, 0.6, 0.9), mean=(0, 0, 0)):
    return G.GaussianSet(np.array([mean], float), np.eye(3)[None], [scale], [mass], [colour])


@pytest.mark.parametrize("scale", [(0.2, 0.3, 0.25), (0.2, 0.3, 1e-4), (0.2, 0.3, 0.0)])
def test_single_gaussian_closed_form(scale):
    gs = one(scale)
    o, d = np.array([0.05, -0.04, -3.0]), np.array([0.0, 0.0, 1.0])
    L, T = oracle.ray_radiance(gs, o, d, background=(0.1, 0.2, 0.3))
    tau = G.optical_depth(gs, o, d, 0, np.inf)[0]
    expect = np.array([0.3, 0.6, 0.9]) * (1 - np.exp(-tau)) + np.array([0.1, 0.2, 0.3]) * np.exp(-tau)
    assert T == pytest.approx(np.exp(-tau), rel=1e-14)
    assert np.allclose(L, expect, rtol=1e-12)


def test_two_separated_gaussians_composite():
    a, b = one((0.1, 0.1, 0.1), 0.5, (1, 0, 0), (0, 0, -1)), one((0.1, 0.1, 0.1), 0.7, (0, 1, 0), (0, 0, 1))
    gs = G.GaussianSet.concat([a, b])
    o, d = np.array([0.01, 0.0, -3.0]), np.array([0.0, 0.0, 1.0])
    L, T = oracle.ray_radiance(gs, o, d)
    ta, tb = (G.optical_depth(x, o, d, 0, np.inf)[0] for x in (a, b))
    expect = np.array([1 - np.exp(-ta), np.exp(-ta) * (1 - np.exp(-tb)), 0])
    assert np.allclose(L, expect, rtol=1e-12, atol=1e-15)
    assert T == pytest.approx(np.exp(-ta - tb))


def test_overlapping_converges_to_stated_tolerance():
    rng = np.random.default_rng(0)
    n = 20
    from mi_shellnoise.model.kernel import euler_xyz_deg
    gs = G.GaussianSet(rng.normal(0, 0.15, (n, 3)), euler_xyz_deg(rng.uniform(-90, 90, (n, 3))),
                       rng.uniform(0.05, 0.2, (n, 3)), rng.uniform(0.01, 0.05, n),
                       rng.uniform(0, 1, (n, 3)))
    o, d = np.array([0.02, 0.01, -2.0]), np.array([0.0, 0.0, 1.0])
    L1, _ = oracle.ray_radiance(gs, o, d)
    L2, _ = oracle.ray_radiance(gs, o, d, subdiv=2 * oracle.SUBDIV)
    assert np.all(np.abs(L1 - L2) <= oracle.TOLERANCE * np.abs(L2).max())


def test_render_is_finite_and_hits_projected_pixel():
    gs = one((0.02, 0.02, 0.02), 1.0, (1, 1, 1), (0.3, 0.2, 0.0))
    cam = Camera((0, 0, 3), (0, 0, 0), (0, 1, 0), 40, (32, 24))
    img = oracle.render(gs, cam)
    assert np.all(np.isfinite(img))
    px, py, _ = cam.project(np.array([0.3, 0.2, 0.0]))
    j, i = np.unravel_index(np.argmax(img[..., 0]), img.shape[:2])
    assert (i, j) == (int(px), int(py))
