"""Closed-form optical depth (docs/MODEL.md s3) against quadrature; sheets and grazing rays."""
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.special import erf

from mi_shellnoise.model import gaussian as G
from mi_shellnoise.model.kernel import euler_xyz_deg


def random_set(rng, n, flat_every=0, far=0.0):
    R = euler_xyz_deg(rng.uniform(-180, 180, (n, 3)))
    s = rng.uniform(0.05, 0.6, (n, 3))
    if flat_every:
        s[::flat_every, 2] = 0.0
    mean = rng.normal(0, 0.3, (n, 3)) + far
    return G.GaussianSet(mean, R, s, rng.uniform(0.1, 2.0, n), rng.uniform(0, 1, (n, 3)))


def quad_depth(gs, i, o, d, t0, t1):
    """Numerical line integral of the truncated volumetric Gaussian i."""
    one = gs.subset([i])
    f = lambda t: G.density(one, o + t * d)[0, 0]
    rg = G.along_ray(one, o, d)
    lo, hi = rg.t_c[0] - rg.sigma[0] * rg.w[0], rg.t_c[0] + rg.sigma[0] * rg.w[0]
    a, b = max(t0, lo), min(t1, hi)
    if rg.w[0] == 0 or a >= b:
        return 0.0
    pts = np.linspace(a, b, 9)
    return sum(quad(f, pts[k], pts[k + 1], epsabs=0, epsrel=1e-13, limit=200)[0] for k in range(8))


def test_optical_depth_against_quadrature():
    rng = np.random.default_rng(1)
    gs = random_set(rng, 60)
    worst = 0.0
    for i in range(len(gs)):
        o = rng.normal(0, 1.5, 3)
        d = gs.mean[i] + rng.normal(0, 0.2, 3) - o
        d /= np.linalg.norm(d)
        t0, t1 = rng.uniform(-1, 1), rng.uniform(2, 4)
        tau = G.optical_depth(gs.subset([i]), o, d, t0, t1)[0]
        ref = quad_depth(gs, i, o, d, t0, t1)
        assert np.isfinite(tau)
        if ref > 1e-12:
            worst = max(worst, abs(tau - ref) / ref)
    assert worst < 1e-9, worst


def test_sheet_is_the_flat_limit():
    """sz = 0: tau = a N2D(hit) / |d.n| (truncated), and equals the limit sz -> 0."""
    rng = np.random.default_rng(2)
    for _ in range(50):
        R = euler_xyz_deg(rng.uniform(-180, 180, (1, 3)))
        s = np.array([[rng.uniform(0.1, 0.5), rng.uniform(0.1, 0.5), 0.0]])
        sheet = G.GaussianSet(np.zeros((1, 3)), R, s, [1.3], [[1, 1, 1]])
        o = rng.normal(0, 2, 3)
        d = rng.normal(0, 0.1, 3) - o
        d /= np.linalg.norm(d)
        n = R[0][:, 2]
        th = -(o @ n) / (d @ n)
        hit = o + th * d
        u, v = hit @ R[0][:, 0] / s[0, 0], hit @ R[0][:, 1] / s[0, 1]
        r2 = u * u + v * v
        # the flat limit of the Gaussian truncated at r_c = 3 (gaussian.py docstring)
        rim = erf(np.sqrt(max(9 - r2, 0) / 2))
        expect = 1.3 * np.exp(-0.5 * r2) / (2 * np.pi * s[0, 0] * s[0, 1]) / abs(d @ n) * rim
        tau = G.optical_depth(sheet, o, d, -10, 10)[0]
        assert tau == pytest.approx(expect, rel=1e-12, abs=1e-300)
        thin = G.GaussianSet(np.zeros((1, 3)), R, s + [0, 0, 1e-7], [1.3], [[1, 1, 1]])
        assert G.optical_depth(thin, o, d, -10, 10)[0] == pytest.approx(expect, rel=1e-5,
                                                                           abs=1e-9)
        assert G.optical_depth(sheet, o, d, -10, th - 1e-9)[0] == 0.0   # a jump at the sheet


@pytest.mark.parametrize("angle", [1e-6, 1e-7, 1e-9, 0.0])
def test_grazing_rays_finite(angle):
    """Rays within 1e-6 rad of a sheet's plane or of a flat volumetric Gaussian: finite, and
    the volumetric case agrees with quadrature."""
    d = np.array([np.cos(angle), 0.0, np.sin(angle)])
    o = np.array([-2.0, 0.05, -1e-3 * np.sin(angle)])
    for sz in (0.0, 1e-4, 1e-2):
        gs = G.GaussianSet(np.zeros((1, 3)), np.eye(3)[None], [[0.3, 0.2, sz]], [1.0],
                           [[1, 1, 1]])
        tau = G.optical_depth(gs, o, d, 0.0, 5.0)[0]
        assert np.isfinite(tau) and tau >= 0
        if sz > 0:
            ref = quad_depth(gs, 0, o, d, 0.0, 5.0)
            assert tau == pytest.approx(ref, rel=1e-9)
        elif angle > 0:   # the ray crosses the sheet's plane at x = -2 + 1e-3: off the disc
            assert tau == 0.0
        else:             # in the plane, through the disc: opaque (capped, not inf)
            assert tau > 0.99 * G.TAU_MAX and np.exp(-tau) == 0.0
    # through the sheet's centre region at the same angle: the sheet depth a N2D / (sx sy |d.n|),
    # finite and growing as 1 / angle (capped at TAU_MAX, never inf)
    if angle > 0:
        sheet = G.GaussianSet(np.zeros((1, 3)), np.eye(3)[None], [[0.3, 0.2, 0.0]], [1.0],
                              [[1, 1, 1]])
        hit = np.array([0.1, 0.05, 0.0])
        r2 = (0.1 / 0.3) ** 2 + (0.05 / 0.2) ** 2
        expect = np.exp(-0.5 * r2) * erf(np.sqrt((9 - r2) / 2)) / (2 * np.pi * 0.3 * 0.2 * np.sin(angle))
        tau = G.optical_depth(sheet, hit - 2.0 * d, d, 0.0, 5.0)[0]
        assert np.isfinite(tau) and tau == pytest.approx(min(expect, G.TAU_MAX), rel=1e-9)


def test_ray_in_sheet_plane_saturates_or_misses():
    gs = G.GaussianSet(np.zeros((1, 3)), np.eye(3)[None], [[0.3, 0.2, 0.0]], [1.0], [[1, 1, 1]])
    d = np.array([1.0, 0, 0])
    tau = G.optical_depth(gs, np.array([-2.0, 0.1, 0]), d, 0, 5)[0]     # through the disc
    assert np.isfinite(tau) and tau >= G.TAU_MAX * 0.99 and np.exp(-tau) == 0.0
    for o in ([-2.0, 0.7, 0.0], [-2.0, 0.1, 1e-3]):                      # beside it, above it
        assert G.optical_depth(gs, np.array(o), d, 0, 5)[0] == 0.0


def test_near_singular_and_far_from_origin():
    rng = np.random.default_rng(4)
    R = euler_xyz_deg(rng.uniform(-180, 180, (1, 3)))
    for far in (0.0, 1e5):
        gs = G.GaussianSet(np.full((1, 3), far), R, [[1.0, 1.0, 1e-4]], [1.0], [[1, 1, 1]])  # cond 1e8
        o = np.full(3, far) + np.array([-2.0, 0.3, 0.1])
        d = np.array([1.0, -0.1, 0.02])
        d /= np.linalg.norm(d)
        tau = G.optical_depth(gs, o, d, 0, 5)[0]
        assert np.isfinite(tau)
        if far == 0:
            base = tau
        else:
            assert tau == pytest.approx(base, rel=1e-6)


def test_erf_diff_tails():
    assert G.erf_diff(10.0, 11.0) > 0
    assert G.erf_diff(-11.0, -10.0) > 0
    assert G.erf_diff(3.0, 3.0) == 0.0


def test_from_covariance_round_trip():
    rng = np.random.default_rng(3)
    gs = random_set(rng, 20, flat_every=4)
    back = G.GaussianSet.from_covariance(gs.mean, gs.covariance(), gs.mass, gs.colour)
    assert np.allclose(back.covariance(), gs.covariance(), atol=1e-12)
    assert np.all(back.flat[::4])
