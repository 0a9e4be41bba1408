"""The GLSL closed form and erf, function by function (shaders/depth_probe.comp), against the
float64 model (docs/MODEL.md s3) and scipy: the pins of common.glsl's ``erf_s``, ``erfc_pos``,
``erf_diff``, ``gauss_seg`` and ``seg_tau``."""
import numpy as np
import pytest
from scipy.special import erf, erfc

from mi_shellnoise.model import gaussian as G
from mi_shellnoise.model.kernel import euler_xyz_deg

moderngl = pytest.importorskip("moderngl")
from realtime import context, gaussians  # noqa: E402
from glsl_probe import probe  # noqa: E402


@pytest.fixture(scope="module")
def ctx():
    return context.create()


def _probe(ctx, mode, args, records=None, rc=3.0):
    return probe(ctx, mode, args, records, rc, n=len(args) if mode == 0 else len(args) // 2)


def test_erf_and_erfc_tail(ctx):
    x = np.linspace(-6, 6, 2401)
    u0 = np.linspace(-4.24, 4.24, 2401)             # |u| <= r_c / sqrt 2, r_c <= 6
    u1 = u0 + np.random.default_rng(0).uniform(0, 0.3, len(u0))
    got = _probe(ctx, 0, np.stack([x, u0, u1, 0 * x], 1))
    assert np.max(np.abs(got[:, 0] - erf(x))) < 5e-7             # A-S 7.1.26: 1.5e-7 + float32
    ax = np.abs(x)
    rel = np.abs(got[:, 1] / erfc(ax) - 1)
    # relative in the tail (no 1 - erf cancellation); the stated bound grows with x: 6e-5 up to
    # the default truncation (u <= 3 / sqrt 2), 4e-3 up to the largest (u <= 6 / sqrt 2)
    assert rel[ax <= 2.13].max() < 6e-5 and rel[ax <= 4.25].max() < 4e-3
    ref = np.where(u0 >= 0, erfc(u0) - erfc(u1), erf(u1) - erf(u0))
    ok = ref > 0
    relerr = np.abs(got[ok, 2] - ref[ok]) / ref[ok]
    tail = (u0[ok] > 3) | (u1[ok] < -3)                       # float32 erf(u1) - erf(u0) = 0 here
    assert tail.sum() > 50 and relerr[tail].max() < 5e-3
    assert np.max(np.abs(got[:, 2] - ref)) < 1e-6                # two erf_s errors at most


def _random_set(n, seed, sheet_every=0):
    rng = np.random.default_rng(seed)
    s = rng.uniform(0.05, 0.4, (n, 3))
    if sheet_every:
        s[::sheet_every, 2] = 0.0
    return G.GaussianSet(rng.uniform(-0.3, 0.3, (n, 3)), euler_xyz_deg(rng.uniform(-180, 180, (n, 3))),
                         s, rng.uniform(0.1, 2.0, n), np.ones((n, 3)), truncation=2.5)


def _rays(n, seed):
    rng = np.random.default_rng(seed)
    o = rng.normal(0, 1, (n, 3))
    o *= 3.0 / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.normal(0, 0.15, (n, 3)) - o                           # towards the centre, near misses
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t0, t1 = rng.uniform(0, 2.5, n), rng.uniform(3.0, 6.0, n)
    t0[::3], t1[::3] = 0.0, 100.0                                # the whole support
    return o, d, t0, t1


def _run_depth(ctx, gs, o, d, t0, t1):
    args = np.zeros((len(gs), 2, 4))
    args[:, 0, :3], args[:, 0, 3], args[:, 1, :3], args[:, 1, 3] = o, t0, d, t1
    return _probe(ctx, 1, args.reshape(-1, 4), gaussians.pack(gs), gs.truncation)


def _ref(gs, o, d, t0, t1):
    out = np.zeros((len(gs), 4))
    for i in range(len(gs)):
        r = G.along_ray(gs.subset([i]), o[i], d[i])
        out[i] = r.optical_depth(t0[i], t1[i])[0], r.t_c[0], (r.sigma * r.w)[0], r.line[0]
    return out


def test_optical_depth_of_volumes_matches_the_model(ctx):
    gs = _random_set(600, 1)
    o, d, t0, t1 = _rays(600, 2)
    got, ref = _run_depth(ctx, gs, o, d, t0, t1), _ref(gs, o, d, t0, t1)
    hit = ref[:, 2] > 0
    assert 0.3 < hit.mean() < 0.95                                # hits and misses both tested
    assert np.all(np.isfinite(got)) and np.all(got[~hit, 0] == 0)
    # float32 rounding of t (about 1e-7 t / sigma in the erf argument) costs at most ~1e-5 of
    # the line mass on a partial interval; over the whole support the depth is relative
    assert np.all(np.abs(got[:, 0] - ref[:, 0]) <= 5e-5 * ref[:, 3])
    whole = (ref[:, 0] > 1e-3) & (t1 == 100.0)
    assert whole.sum() > 50
    assert np.max(np.abs(got[whole, 0] - ref[whole, 0]) / ref[whole, 0]) < 1e-4
    assert np.allclose(got[hit, 3], ref[hit, 3], rtol=1e-4)     # line mass
    assert np.allclose(got[hit, 1], ref[hit, 1], atol=2e-5)       # t_c
    assert np.allclose(got[hit, 2], ref[hit, 2], rtol=1e-3, atol=1e-4)   # support half-width


def test_sheets_are_thin_volumes_with_the_sheet_depth(ctx):
    """A sheet (scale 0) is 1e-7 thin in GLSL: its crossing depth is the model's sheet depth."""
    gs = _random_set(600, 3, sheet_every=1)
    o, d, t0, t1 = _rays(600, 4)
    t0[:], t1[:] = 0.0, 100.0
    got, ref = _run_depth(ctx, gs, o, d, t0, t1), _ref(gs, o, d, t0, t1)
    big = ref[:, 0] > 1e-3
    assert big.mean() > 0.3
    assert np.max(np.abs(got[big, 0] - ref[big, 0]) / ref[big, 0]) < 1e-4
    assert np.all(np.abs(got[:, 0] - ref[:, 0]) <= 5e-5 * ref[:, 3] + 1e-6)


def test_grazing_and_in_plane_rays_stay_finite_and_capped(ctx):
    n = 64
    ang = np.concatenate([np.geomspace(1e-9, 1e-2, n - 1), [0.0]])
    gs = G.GaussianSet(np.zeros((n, 3)), np.tile(np.eye(3), (n, 1, 1)),
                       np.tile([0.3, 0.2, 0.0], (n, 1)), np.ones(n), np.ones((n, 3)))
    d = np.stack([np.cos(ang), 0 * ang, np.sin(ang)], 1)
    o = np.tile([-2.0, 0.05, 0.0], (n, 1)) - 2.0 * d + [2.0, 0, 0]
    got = _run_depth(ctx, gs, o, d, np.zeros(n), np.full(n, 10.0))
    assert np.all(np.isfinite(got)) and np.all(got[:, 0] >= 0) and np.all(got[:, 0] <= 1e4)
    ref = _ref(gs, o, d, np.zeros(n), np.full(n, 10.0))[:, 0]
    steep = ang > 1e-4                          # where float32 resolves the crossing
    assert np.allclose(got[steep, 0], np.minimum(ref[steep], 1e4), rtol=2e-3)
    assert got[-1, 0] == pytest.approx(1e4)       # in the plane: capped at 1e4 (opaque)
