"""Splatting methods (sorted, oit, hybrid, instancing) against the float64 oracle."""
import numpy as np
import pytest

from mi_shellnoise.camera import Camera
from mi_shellnoise.model import oracle
from mi_shellnoise.model.gaussian import GaussianSet

pytest.importorskip("moderngl")
from realtime.renderer import Renderer  # noqa: E402

BG = (0.1, 0.2, 0.3)


def isolated(seed=1):
    """12 isolated Gaussians (random frames and scales, every third a sheet), no overlap."""
    rng = np.random.default_rng(seed)
    pts = np.array([[x, y, 0] for x in (-0.9, -0.3, 0.3, 0.9) for y in (-0.6, 0, 0.6)], float)
    n = len(pts)
    Q = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0]
    sc = rng.uniform(0.03, 0.09, (n, 3))
    sc[::3, 2] = 0.0
    return GaussianSet(pts + rng.normal(0, 0.05, (n, 3)) * [1, 1, 3], Q, sc,
                       rng.uniform(0.003, 0.03, n), rng.uniform(0, 1, (n, 3)))


@pytest.fixture(scope="module")
def scene():
    gs = isolated()
    cam = Camera(origin=(0.3, 0.2, 4.0), resolution=(64, 48))
    return gs, cam, oracle.render(gs, cam, BG)


def test_sorted_matches_oracle_without_lowpass(scene):
    """Stated bound: |sorted - oracle| < 2e-5 per pixel (float32, erf to 1.5e-7)."""
    gs, cam, ref = scene
    img = Renderer(gs, cam, BG).render("sorted", lowpass=0.0)
    assert np.isfinite(img).all()
    assert np.abs(img[..., :3] - ref).max() < 2e-5
    T = np.array([oracle.ray_radiance(gs, cam.origin, d)[1] for d in cam.pixel_rays().reshape(-1, 3)])
    assert np.abs((1 - img[..., 3]).ravel() - T).max() < 2e-5


def pixel_depth_sum(gs, cam):
    """Expected sum over pixels of optical depth: each truncated Gaussian puts 0.9707 a of
    optical depth x area (perpendicular to the rays) on screen; a pixel at distance r covers
    r^2 (2 tan / H)^2 cos^3(theta) of it."""
    from scipy.stats import chi2
    v = gs.mean - np.asarray(cam.origin)
    r = np.linalg.norm(v, axis=1)
    cos = (v @ cam.basis()[2]) / r
    px = (2 * np.tan(np.radians(cam.fov_y_deg) / 2) / cam.height) ** 2 * cos ** 3 * r ** 2
    return np.sum(chi2.cdf(gs.truncation ** 2, 3) * gs.mass / px)


def test_lowpass_keeps_the_optical_depth(scene):
    """Filtering the optical depth (footprint "depth", classic EWA) spreads a kernel's optical
    depth over pixels but keeps its total (2 %); the default pixel box keeps the opacity
    integral instead (tests/test_realtime_footprint.py), sub-pixel kernels:
    tests/test_realtime_hard.py."""
    gs, cam, ref = scene
    r = Renderer(gs, cam, BG)
    want = pixel_depth_sum(gs, cam)
    tau = lambda img: -np.log(1 - img[..., 3].astype(np.float64)).sum()
    for lp in (0.3, None):
        assert abs(tau(r.render("sorted", footprint="depth", lowpass=lp)) / want - 1) < 0.02


@pytest.mark.parametrize("method,knobs", [("oit", {"weight": w}) for w in (0, 7, 8, 9, 10)]
                         + [("hybrid", {})])
def test_oit_and_hybrid_exact_on_isolated_kernels(scene, method, knobs):
    """One kernel per pixel: WBOIT's normalisation is exact, so it equals sorted."""
    gs, cam, ref = scene
    r = Renderer(gs, cam, BG)
    a = r.render(method, lowpass=0.0, ns=0, **knobs)          # analytic optical depth
    assert np.isfinite(a).all()
    assert np.abs(a[..., :3] - ref).max() < 2e-5


def test_sampled_kernels_converge_to_analytic(scene):
    """Eq. 10 with ns samples per kernel ray against the analytic optical depth."""
    gs, cam, _ = scene
    r = Renderer(gs, cam, BG)
    exact = r.render("sorted")
    errs = [np.abs(r.render("sorted", ns=n) - exact).max() for n in (4, 16, 64)]
    assert errs[2] < 2e-3 and errs[2] < errs[0]


def test_wboit_differs_from_sorted_when_kernels_overlap():
    """Overlapping kernels of different colours: the revealage stays exact, the colour not."""
    rng = np.random.default_rng(3)
    n = 40
    gs = GaussianSet(rng.normal(0, 0.15, (n, 3)), np.tile(np.eye(3), (n, 1, 1)),
                     rng.uniform(0.05, 0.1, (n, 3)), rng.uniform(0.002, 0.01, n),
                     rng.uniform(0, 1, (n, 3)))
    cam = Camera(origin=(0, 0, 2.5), resolution=(40, 40))
    r = Renderer(gs, cam, BG)
    same = {"ns": 0, "footprint": "box"}                 # one pixel filter for both
    s, o = r.render("sorted", **same), r.render("oit", **same)
    assert np.abs(s[..., 3] - o[..., 3]).max() < 1e-5           # revealage: exact
    assert np.abs(s[..., :3] - o[..., :3]).max() > 1e-3          # colour mix: approximate


def test_instancing_is_opaque_and_depth_tested():
    """Two overlapping opaque kernels: the nearer one's colour, alpha 1, background elsewhere."""
    gs = GaussianSet([[0, 0, 0], [0.05, 0, -0.5]], np.tile(np.eye(3), (2, 1, 1)),
                     [[0.1, 0.1, 0.1]] * 2, [0.001, 1.0], [[1, 0, 0], [0, 1, 0]])
    cam = Camera(origin=(0, 0, 3), resolution=(32, 32))
    img = Renderer(gs, cam, BG).render("instancing", radius=1.0)   # 1-sigma shapes, any mass
    c = img[16, 16]
    assert np.allclose(c, [1, 0, 0, 1], atol=1e-6)
    assert np.allclose(img[0, 0], list(BG) + [0.0])


def test_camera_convention_tiny_kernel_lands_on_projected_pixel():
    """A tiny kernel lands on the pixel camera.project gives (camera.py is pinned to Mitsuba's
    perspective sensor by the Mitsuba tests; test_camera_matches_mitsuba checks it here too)."""
    cam = Camera(origin=(0.4, -0.3, 3.0), target=(0.1, 0.2, 0.0), up=(0.1, 1, 0),
                 fov_y_deg=35.0, resolution=(61, 37))
    pts = np.array([[0.3, 0.1, 0.2], [-0.5, 0.4, -0.3], [0.6, -0.2, 0.5]])
    for p in pts:
        gs = GaussianSet([p], [np.eye(3)], [[1e-3] * 3], [1e-5], [[1, 1, 1]])
        px, py, _ = cam.project(p)
        for m in ("sorted", "instancing"):
            # instancing's opaque 1-sigma shape dilated by 0.3 px^2 reaches the pixel centre
            # nearest the kernel (its default shape, of the kernel's coverage, is a tiny dot)
            img = Renderer(gs, cam).render(m, **({"lowpass": 0.3, "radius": 1.0}
                                                 if m == "instancing" else {}))
            j, i = np.unravel_index(np.argmax(img[..., 3]), img.shape[:2])
            assert (i, j) == (int(px), int(py)), (m, p, (i, j), (px, py))


def test_camera_matches_mitsuba():
    """The same tiny emitter seen by Mitsuba's perspective sensor (mi_shellnoise.mitsuba.render)."""
    mi = pytest.importorskip("mitsuba")
    import mi_shellnoise  # noqa: F401  (libLLVM path first)
    mi.set_variant("llvm_ad_rgb")
    from mi_shellnoise.mitsuba.render import scene_dict
    cam = Camera(origin=(0.4, -0.3, 3.0), target=(0.1, 0.2, 0.0), up=(0.1, 1, 0),
                 fov_y_deg=35.0, resolution=(61, 37))
    p = [0.3, 0.1, 0.2]
    scn = mi.load_dict(scene_dict(cam, 4, extra={"ball": {
        "type": "sphere", "center": p, "radius": 0.004,
        "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [1, 1, 1]}}}}))
    ref = np.array(mi.render(scn, integrator=mi.load_dict({"type": "direct"}), spp=16))[..., 0]
    gs = GaussianSet([p], [np.eye(3)], [[1e-3] * 3], [1e-5], [[1, 1, 1]])
    img = Renderer(gs, cam).render("sorted", lowpass=0.3)    # the 1e-3 kernel reaches a centre
    assert np.unravel_index(np.argmax(ref), ref.shape) == np.unravel_index(
        np.argmax(img[..., 3]), ref.shape)


def test_gpu_bitonic_sort_orders_back_to_front():
    """sorted's GPU sort (bitonic.comp) gives a back-to-front permutation, as the CPU sort."""
    from realtime import context
    from realtime import sorted as sorted_mod
    rng = np.random.default_rng(4)
    n = 5000                                     # pads to 8192: local and global steps
    gs = GaussianSet(rng.uniform(-1, 1, (n, 3)), np.tile(np.eye(3), (n, 1, 1)),
                     np.full((n, 3), 0.01), np.full(n, 1e-6), np.ones((n, 3)))
    r = Renderer(gs, Camera(resolution=(8, 8)))
    d = np.sum((gs.mean - np.asarray(r.camera.origin)) ** 2, 1)
    for mode in ("cpu", "gpu"):
        o = np.frombuffer(sorted_mod.sort_order(r, context.Timer(r.ctx), sort=mode).read(4 * n),
                          np.uint32)
        assert np.array_equal(np.sort(o), np.arange(n))
        assert np.all(np.diff(d[o]) <= 1e-5 * d.max())


def test_instancing_shapes_cover_what_the_kernels_cover():
    """Instancing's default shapes (opaque ellipses of each Gaussian's opacity integral): 400
    random sub-pixel to pixel-sized kernels, apart; the pixels they hit (4x4 supersampled, a
    fraction of each pixel) add up to the kernels' coverage within 10 %, where 1-sigma shapes
    are off by their mass (faint kernels drawn solid, dense ones too small)."""
    from realtime import footprint as F
    rng = np.random.default_rng(8)
    n = 400
    cam = Camera(origin=(0, 0, 4.0), resolution=(96, 96), fov_y_deg=40.0)
    px = 2 * 4 * np.tan(np.radians(20)) / 96
    g = (np.arange(20) - 9.5) * 4.6 * px
    pos = np.array([[x, y, 0.0] for x in g for y in g])
    s = np.exp(rng.uniform(np.log(0.1), np.log(0.8), n)) * px
    tau = np.exp(rng.uniform(np.log(0.05), np.log(20), n))
    gs = GaussianSet(pos, np.tile(np.eye(3), (n, 1, 1)), np.repeat(s[:, None], 3, 1),
                     tau * 2 * np.pi * s * s, np.ones((n, 3)))
    want = np.sum(2 * np.pi * s * s * F.ein_rc(tau, 3.0)) / px ** 2
    r = Renderer(gs, cam, BG)
    got = r.render("instancing", supersample=4)[..., 3].astype(np.float64).sum()
    one_sigma = r.render("instancing", supersample=4, radius=1.0)[..., 3].astype(np.float64).sum()
    assert abs(got / want - 1) < 0.1, (got, want)
    assert abs(one_sigma / want - 1) > 0.2, (one_sigma, want)
