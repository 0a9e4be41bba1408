"""The pixel footprint (realtime/footprint.py, its GLSL twin in shaders/common.glsl): the
closed forms against numerical integration in float64, the GLSL functions against them
(shaders/depth_probe.comp), and rendered footprints against a supersampled oracle."""
import numpy as np
import pytest
from scipy import integrate, special

from realtime import footprint as F

RC = 3.0


def ein_quad(x):
    return integrate.quad(lambda t: -np.expm1(-t) / t, 0, x, limit=400)[0]


def truncated_coverage(tau0, rc=RC):
    """Opacity integral over 2 pi P of a Gaussian truncated at rc (its projected profile
    tau0 e^-u erf(sqrt(rc^2 / 2 - u)), u = e2 / 2), by quadrature."""
    U = rc * rc / 2
    f = lambda u: -np.expm1(-tau0 * np.exp(-u) * special.erf(np.sqrt(max(U - u, 0.0))))
    return integrate.quad(f, 0, U, limit=400, points=[U - 1e-3])[0]


def test_ein_against_quadrature():
    xs = np.array([1e-7, 1e-3, 0.1, 0.5, 0.999, 1.0, 1.001, 2.0, 4.0, 10.0, 100.0, 1e4])
    want = np.array([ein_quad(x) for x in xs])
    assert np.max(np.abs(F.ein(xs) / want - 1)) < 1e-8
    x = np.geomspace(1e-8, 1e4, 4001)
    assert np.max(np.abs(F.ein_inv(F.ein(x)) / x - 1)) < 1e-9
    assert F.ein_inv(0.0) == 0.0


def test_truncated_coverage_against_quadrature():
    """ein_rc, the stated approximation of the truncated Gaussian's opacity integral: within
    2.5 % for peak optical depths 1e-4 .. 1e4 at r_c = 3 (exact mass for faint kernels)."""
    for t in (1e-4, 0.01, 0.3, 1.0, 3.0, 10.0, 100.0, 1e4):
        assert abs(F.ein_rc(t, RC) / truncated_coverage(t) - 1) < 0.025, t
    assert abs(F.ein_rc(1e-6, RC) / (1e-6 * F.mass_in_rc(RC)) - 1) < 1e-5
    x = np.geomspace(1e-6, 40, 2001)
    assert np.max(np.abs(F.ein_rc_inv(F.ein_rc(x, RC), RC) / x - 1)) < 1e-6


def test_filtered_gaussian_keeps_the_opacity_integral():
    """The Gaussian filter's mass factor: a 2D Gaussian of peak tau0, filtered by an isotropic
    Gaussian (its covariance + b^2, peak rho tau0), scaled by c, has the unfiltered one's
    opacity integral (numerical 2D integration of the truncated profiles, 2.5 %), while the
    unscaled one (the optical depth filtered, c = 1) covers 20 % to 2x too much when dense."""
    for s, b2 in ((0.05, 1 / 12), (0.3, 1 / 12), (1.0, 1 / 12), (0.2, 0.3)):
        for tau0 in (0.3, 3.0, 30.0):
            rho = s * s / (s * s + b2)
            c = F.gauss_scale(tau0, rho, RC)
            want = truncated_coverage(tau0)
            got = truncated_coverage(c * rho * tau0) / rho      # area factor of the filtered: P / rho
            assert abs(got / want - 1) < 0.025, (s, tau0, got, want)
            if tau0 >= 3 and s <= 0.3:
                assert truncated_coverage(rho * tau0) / rho / want > 1.2
    assert F.gauss_scale(5.0, 1.0, RC) == pytest.approx(1.0, rel=1e-9)       # nothing filtered
    assert F.gauss_scale(0.0, 0.5, RC) == 1.0


def test_the_pixel_bench_covers_exactly_the_methods_with_a_footprint():
    from realtime.renderer import METHOD_KNOBS
    from validation.pixel import SPLAT_METHODS
    assert len(set(SPLAT_METHODS)) == len(SPLAT_METHODS)
    assert set(SPLAT_METHODS) == {m for m, k in METHOD_KNOBS.items() if "footprint" in k}


def test_projected_area_of_sheets_and_volumes():
    rng = np.random.default_rng(2)
    for _ in range(20):
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        s = rng.uniform(0.1, 2, 3)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        S = R @ np.diag(s ** 2) @ R.T
        want = np.sqrt(np.linalg.det(S) * d @ np.linalg.solve(S, d))
        assert F.projected_area(s, R.T @ d) == pytest.approx(want, rel=1e-10)
    # a sheet (normal = z) seen at angle theta from its normal: P = sx sy cos(theta)
    th = 0.3
    assert F.projected_area([0.2, 0.5, 0.0], [np.sin(th), 0, np.cos(th)]) == pytest.approx(0.1 * np.cos(th))
    assert F.projected_area([0.2, 0.5, 0.0], [1.0, 0, 0]) == 0.0                # edge-on: no area


def box_profile_coverage(T, sx, sy, rc=RC, n=200):
    """Opacity integral of T (box * N(sx^2)) (box * N(sy^2)) x the truncation of the dilated
    Gaussian (box width 1), on a finer grid than the table's."""
    def axis(s):
        v = s * s + 1 / 12
        h = rc * np.sqrt(v)
        x = (np.arange(n) + 0.5) / n * 2 * h - h
        k = 0.5 * (special.erf((x + 0.5) / (np.sqrt(2) * s)) - special.erf((x - 0.5) / (np.sqrt(2) * s)))
        return x, k, v, 2 * h / n
    (x, kx, vx, dx), (y, ky, vy, dy) = axis(sx), axis(sy)
    e2 = y[:, None] ** 2 / vy + x[None, :] ** 2 / vx
    K = np.outer(ky, kx) * special.erf(np.sqrt(np.maximum(rc * rc - e2, 0) / 2))
    return float(np.sum(-np.expm1(-T * K)) * dx * dy)


@pytest.fixture(scope="module")
def table():
    return F.box_table(RC)


def test_box_table_keeps_the_opacity_integral(table):
    """The box's mass factor between the table's samples: the box-shaped profile scaled by c
    covers the kernel's exact opacity integral (1.5 %, finer grid, off-grid points); faint or
    wide kernels keep c ~ 1, dense sub-pixel ones get the flat box's -ln(1 - A) / M."""
    for sx, sy, tau0 in ((0.05, 0.07, 3.0), (0.3, 0.12, 10.0), (0.45, 0.9, 0.5), (1.3, 0.6, 30.0),
                         (0.2, 0.2, 0.01)):
        c = float(F.box_scale(tau0, sx, sy, table)[0])
        want = 2 * np.pi * sx * sy * F.truncated_coverage(tau0, RC)[0]
        got = box_profile_coverage(c * 2 * np.pi * sx * sy * tau0, sx, sy)
        assert abs(got / want - 1) < 0.015, (sx, sy, tau0, c, got, want)
    assert F.box_scale(1e-4, 1.9, 1.9, table)[0] == pytest.approx(1.0, abs=2e-3)
    A = 2 * np.pi * 0.01 * 0.01 * F.truncated_coverage(20.0, RC)[0]          # ~0.01 px: flat box
    flat = -np.log1p(-A) / (2 * np.pi * 0.01 * 0.01 * 20.0 * 0.99)
    assert float(F.box_scale(20.0, 0.01, 0.01, table)[0]) == pytest.approx(flat, rel=0.03)


moderngl = pytest.importorskip("moderngl")
from realtime import context  # noqa: E402
from glsl_probe import probe as run_probe  # noqa: E402


def test_glsl_footprint_functions_match_the_twin():
    ctx = context.create()
    x = np.concatenate([np.geomspace(1e-6, 1e4, 600), [0.0, 0.999, 1.0, 1.001]])
    y = np.concatenate([np.geomspace(1e-6, 9.0, 600), [0.0, 1.0, 2.0, 4.4]])
    got = run_probe(ctx, 2, np.stack([x, y, 0 * x, 0 * x], 1), rc=RC)
    assert np.isfinite(got).all()
    x32, y32 = x.astype(np.float32).astype(np.float64), y.astype(np.float32).astype(np.float64)
    rel = lambda a, b: np.abs(a - b) / np.maximum(np.abs(b), 1e-30)
    assert rel(got[:, 0], F.ein(x32)).max() < 2e-5                    # series / A-S 5.1.54
    ok = y32 > 0
    assert rel(got[ok, 1], F.ein_inv(y32[ok])).max() < 1e-4 and got[~ok, 1].max() == 0
    assert rel(got[:, 2], F.ein_rc(x32, RC)).max() < 1e-3             # Ein(x) - Ein(x q) cancels
    fine = ok & (y32 < 4.0)                                           # below saturation (4.55)
    assert rel(got[fine, 3], F.ein_rc_inv(y32[fine], RC)).max() < 2e-3


def test_glsl_box_table_matches_the_twin(table):
    """common.glsl box_scale (the 3D texture, trilinear) against footprint.box_scale."""
    from realtime.renderer import Renderer
    ctx = context.create()
    rng = np.random.default_rng(3)
    n = 300
    args = np.stack([10 ** rng.uniform(-4, 4, n), rng.uniform(0.001, 2, n), rng.uniform(0.001, 2, n),
                     np.zeros(n)], 1)
    r = Renderer(GaussianSet(np.zeros((1, 3)), [np.eye(3)], [[0.1] * 3], [0.01], [[1, 1, 1]]),
                 CAM)
    got = run_probe(ctx, 3, args, rc=RC, lowpass=1 / 12, setup=r.bind_box_table)[:, 0]
    want = F.box_scale(args[:, 0], args[:, 1], args[:, 2], table)
    assert np.isfinite(got).all() and np.max(np.abs(got / want - 1)) < 0.02


# --------------------------------------------------------------------------- rendered

from mi_shellnoise.camera import Camera  # noqa: E402
from mi_shellnoise.model import oracle  # noqa: E402
from mi_shellnoise.model.gaussian import GaussianSet  # noqa: E402
from realtime.renderer import METHODS, Renderer  # noqa: E402

BG = (0.2, 0.3, 0.4)
CAM = Camera(origin=(0.0, 0.0, 4.0), resolution=(26, 26), fov_y_deg=30.0)
PX = 2 * 4 * np.tan(np.radians(15)) / 26          # world size of a pixel at the kernels


def probe_set(seed=4):
    """16 kernels on a jittered 4x4 grid 6.5 px apart (no overlap: support <= 3 px), 0.03 to
    1 px, optical depth 0.3 to 30, every third a sheet, random frames: sub-pixel to pixel
    sized, faint and dense."""
    rng = np.random.default_rng(seed)
    g = (np.arange(4) - 1.5) * 6.5 * PX
    pos = np.array([[x, y, 0.0] for x in g for y in g]) + np.column_stack(
        [rng.uniform(-0.5, 0.5, (16, 2)) * PX, np.zeros(16)])
    n = len(pos)
    Q = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0]
    s = np.exp(rng.uniform(np.log(0.03), np.log(1.0), n))[:, None] * rng.uniform(0.5, 1, (n, 3)) * PX
    s[::3, 2] = 0.0
    tau = np.exp(rng.uniform(np.log(0.3), np.log(30), n))
    mass = tau * 2 * np.pi * s[:, 0] * np.maximum(s[:, 1], 1e-9)
    return GaussianSet(pos, Q, s, mass, rng.uniform(0.2, 1, (n, 3)))


@pytest.fixture(scope="module")
def probe():
    gs = probe_set()
    return gs, oracle.render(gs, CAM, BG, spp_grid=8)          # the box-filtered pixels


def test_footprint_against_the_supersampled_oracle(probe):
    """Sorted splatting of isolated sub-pixel to pixel-sized kernels against the 8x8 box-filtered
    oracle: the pixel box (default) within 0.006 RMS of radiance, 4x better than pixel-centre
    point samples and 5x better than filtering the optical depth by 0.3 px^2 (the old default)."""
    gs, ref = probe
    r = Renderer(gs, CAM, BG)
    err = lambda **k: float(np.sqrt(np.mean((r.render("sorted", **k)[..., :3] - ref) ** 2)))
    box, gauss = err(), err(footprint="gauss")
    point, old = err(lowpass=0.0), err(lowpass=0.3, footprint="depth")
    assert box < 0.006 and gauss < 0.006, (box, gauss)          # measured 0.0039 both
    assert box < point / 4 and box < old / 5, (box, point, old)  # 0.018 and 0.028


def test_supersampling_is_the_box_of_sub_pixel_centres(probe):
    """supersample N without a filter = the oracle's N x N grid per pixel (to float32)."""
    gs, _ = probe
    r = Renderer(gs, CAM, BG)
    ref = oracle.render(gs, CAM, BG, spp_grid=2)
    img = r.render("sorted", lowpass=0.0, supersample=2)
    assert img.shape == (26, 26, 4) and r.last_stats["supersample"] == 2
    assert np.abs(img[..., :3] - ref).max() < 2e-5
    with pytest.raises(ValueError):
        r.render("sorted", supersample=0)
    with pytest.raises(ValueError):
        r.render("sorted", supersample=2.5)


def test_subpixel_kernel_deposits_its_coverage_wherever_it_lies():
    """A 0.05 px kernel moved across a pixel: the box deposits its opacity integral whatever its
    sub-pixel position (within 7 %: the filtered Gaussian's truncation cuts the box's corners);
    the box's Gaussian approximation varies by 2x (it is no partition of unity at 1/12 px^2)."""
    cam = Camera(origin=(0.0, 0.0, 4.0), resolution=(8, 8), fov_y_deg=30.0)
    px = 2 * 4 * np.tan(np.radians(15)) / 8
    s, tau0 = 0.05 * px, 3.0
    want = 2 * np.pi * s * s * F.ein_rc(tau0, RC) / px ** 2          # px^2 (on axis)
    sums = {"box": [], "gauss": []}
    for off in np.linspace(0, 0.5, 6):
        gs = GaussianSet([[off * px, off * px * 0.6, 0.0]], [np.eye(3)], [[s, s, s]],
                         [tau0 * 2 * np.pi * s * s], [[1, 1, 1]])
        r = Renderer(gs, cam)
        for fp in sums:
            sums[fp].append(float(r.render("sorted", footprint=fp)[..., 3].astype(np.float64).sum()))
    box, gauss = np.array(sums["box"]) / want, np.array(sums["gauss"]) / want
    assert np.abs(box - 1).max() < 0.07, box
    assert gauss.max() / gauss.min() > 2, gauss


@pytest.mark.parametrize("footprint", ["box", "gauss", "depth"])
def test_no_nan_for_tiny_huge_edge_on_and_flat_splats(footprint):
    """1e-6 px and 1e4 px kernels, sheets face-on, oblique and exactly edge-on, the camera
    inside a kernel: every method finite, opacity in [0, 1], natively and supersampled."""
    cam = Camera(origin=(0.0, 0.0, 3.0), resolution=(17, 15))
    px = 2 * 3 * np.tan(np.radians(20)) / 15
    frames = [np.eye(3), np.eye(3), np.array([[1, 0, 0], [0, 0, 1], [0, 1, 0]], float),
              np.linalg.qr(np.array([[1, 0.3, 0], [0, 1, 0.7], [0.2, 0, 1]]))[0], np.eye(3)]
    gs = GaussianSet([[0.1, 0, 0], [0.0, 0.2, -1.0], [0.3, 0, 0], [-0.3, -0.2, 0], [0, 0, 2.9]],
                     frames, [[1e-6 * px] * 3, [1e4 * px] * 3, [0.1, 0.2, 0.0], [0.05, 0.1, 0.0],
                              [0.5, 0.5, 0.5]],
                     [1e-14, 1e3, 0.5, 1e-8, 0.01], [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0],
                                                     [0, 1, 1]])
    r = Renderer(gs, cam, BG)
    for m in METHODS:
        k = {"step": 0.05} if m == "raymarch" else {"footprint": footprint}
        for n in (1, 2):
            img = r.render(m, supersample=n, **k)
            assert np.isfinite(img).all(), (m, n)
            assert img[..., 3].min() >= 0 and img[..., 3].max() <= 1 + 1e-6, (m, n)


def test_coverage_masks_keep_isolated_kernels_and_share_overlapping_ones(probe):
    """sorted msaa=4 (sub-pixel coverage masks): on isolated kernels as accurate as without
    (0.006 against the 8x8 oracle); on 60 sub-pixel kernels stacked on one spot of a pixel
    (the pixel's transmittance is 1 - their shared coverage, not the product of each one's
    pixel-averaged transmittance) 4x closer to the 16x16 oracle than without masks."""
    gs, ref = probe
    r = Renderer(gs, CAM, BG)
    img = r.render("sorted", msaa=4, measured=False)      # the code's footprint (the box)
    assert np.isfinite(img).all() and np.sqrt(np.mean((img[..., :3] - ref) ** 2)) < 0.006
    cam = Camera(origin=(0.0, 0.0, 4.0), resolution=(4, 4), fov_y_deg=30.0)
    px = 2 * 4 * np.tan(np.radians(15)) / 4
    n, s = 60, 0.08 * px
    rng = np.random.default_rng(1)
    # pixel (1, 1), a quarter pixel from its top-left corner, stacked in depth
    pos = np.column_stack([[-0.75 * px, 0.75 * px] + rng.normal(0, 0.03 * px, (n, 2)),
                           np.linspace(0, -0.5, n)])
    stack = GaussianSet(pos, np.tile(np.eye(3), (n, 1, 1)), np.full((n, 3), s),
                        np.full(n, 1.0 * 2 * np.pi * s * s), np.ones((n, 3)))
    want = oracle.render(stack, cam, BG, pixels=[(0, 1), (1, 1)], spp_grid=16)
    rs = Renderer(stack, cam, BG)
    got = {k: rs.render("sorted", msaa=k, measured=False)[1, :2, :3] for k in (0, 4)}
    err = {k: np.abs(v - want).max() for k, v in got.items()}
    assert err[4] < 0.1 and err[4] < 0.25 * err[0], err        # measured 0.061 against 0.52
    with pytest.raises(ValueError):
        rs.render("sorted", msaa=2)


# ------------------------------------------------------------- the moment-matched filter

def f1_quad(x):
    return integrate.quad(lambda u: u * -np.expm1(-x * np.exp(-u)), 0, 60 + np.log1p(x), limit=400)[0]


def test_f1_and_kappa_against_quadrature():
    """F1 (the opacity profile's second moment) against quadrature; kappa is 1 for faint
    kernels, grows with the peak, and is the truncated disc's at saturation."""
    xs = np.array([1e-6, 1e-2, 0.5, 1.0, 3.9, 4.0, 4.1, 10.0, 100.0, 1e4])
    want = np.array([f1_quad(x) for x in xs])
    assert np.max(np.abs(F.f1(xs) / want - 1)) < 5e-4                  # 2.5e-4 at the split
    k = F.kappa(np.geomspace(1e-6, 1e4, 200), RC)
    assert abs(k[0] - 1) < 1e-5 and np.all(np.diff(k) > -1e-9) and 2.3 < k[-1] < 2.4


def test_moment_peak_solves_its_equation():
    rng = np.random.default_rng(0)
    tau0, rho = 10 ** rng.uniform(-4, 4, 4000), 10 ** rng.uniform(-6, 0, 4000)
    H = lambda t: F.ein_rc(t, RC) / F.kappa(t, RC)
    y = rho * H(tau0)
    t = F.moment_peak(y, tau0, RC)
    err = np.abs(H(t) / y - 1)
    assert np.isfinite(t).all() and np.all(t <= tau0 * (1 + 1e-12))
    assert err.max() < 0.006 and np.percentile(err, 99) < 1e-5
    assert F.moment_peak(0.0, 3.0, RC) == 0.0


def _opacity_moments(img, X, Y, h):
    m = img.sum() * h * h
    return m, (img * X ** 2).sum() * h * h / m, (img * Y ** 2).sum() * h * h / m


def test_moment_filter_keeps_coverage_and_spread_of_dense_blades():
    """The box-filtered opacity of a dense elongated Gaussian (a grass blade's tip seen from
    far: 0.2 x 0.75 px, peak 3 to 30) against the filtered kernel's opacity, on a 2D grid:
    the moment-matched filter keeps its integral (2 %) and its variance along both axes (5 %);
    the plain dilation (covariance + B, peak from the integral, the previous filter) keeps
    the integral but its long axis is 11 % to 38 % too narrow (the tips' coverage lost)."""
    from scipy.signal import fftconvolve
    h = 0.02
    x = np.arange(-7, 7, h)
    X, Y = np.meshgrid(x, x)
    box = ((np.abs(X) < 0.5) & (np.abs(Y) < 0.5)).astype(float)
    box /= box.sum()

    def prof(sx, sy, t):       # truncated at rc (the disc of ein_rc's model)
        e2 = X ** 2 / sx ** 2 + Y ** 2 / sy ** 2
        return np.where(e2 < RC * RC, -np.expm1(-t * np.exp(-0.5 * e2)), 0.0)
    for sx, sy, tau0 in ((0.2, 0.75, 3.0), (0.2, 0.75, 10.0), (0.1, 0.75, 30.0), (0.3, 0.3, 10.0)):
        true = fftconvolve(prof(sx, sy, tau0), box, mode="same")
        A, vx, vy = _opacity_moments(true, X, Y, h)
        P = sx * sy
        k0 = float(F.kappa(tau0, RC))
        Vx, Vy = k0 * sx * sx + 1 / 12, k0 * sy * sy + 1 / 12
        t, k1, c = F.moment_filter(tau0, P, np.sqrt(Vx * Vy), RC)
        got = prof(np.sqrt(Vx / k1), np.sqrt(Vy / k1), float(t))
        gA, gx, gy = _opacity_moments(got, X, Y, h)
        assert abs(gA / A - 1) < 0.02 and abs(gx / vx - 1) < 0.05 and abs(gy / vy - 1) < 0.05, \
            (sx, sy, tau0, gA / A, gx / vx, gy / vy)
        assert float(c) == pytest.approx(float(t) / (P / np.sqrt(Vx * Vy) * float(k1) * tau0))
        if sy > 2 * sx:        # the old dilation: integral kept, long axis too narrow
            Dx, Dy = sx * sx + 1 / 12, sy * sy + 1 / 12
            t_old = F.ein_rc_inv(P / np.sqrt(Dx * Dy) * F.ein_rc(tau0, RC), RC)
            oA, _, oy = _opacity_moments(prof(np.sqrt(Dx), np.sqrt(Dy), float(t_old)), X, Y, h)
            assert abs(oA / A - 1) < 0.03 and oy / vy < 0.9, (sx, sy, tau0, oA / A, oy / vy)


def test_glsl_moment_filter_matches_the_twin():
    """common.glsl kappa, ein_f1 (F1) and moment_peak (float32, 5 steps) against the twin:
    the peak t to 1e-4 (median), the opacity integral it keeps within 1 % everywhere."""
    ctx = context.create()
    rng = np.random.default_rng(5)
    n = 500
    x = np.concatenate([np.geomspace(1e-6, 1e4, n - 4), [0.0, 3.999, 4.0, 4.001]])
    tau0 = 10 ** rng.uniform(-4, 4, n)
    y = 10 ** rng.uniform(-6, 0, n) * F.ein_rc(tau0, RC) / F.kappa(tau0, RC)
    got = run_probe(ctx, 4, np.stack([x, y, tau0, 0 * x], 1), rc=RC)
    assert np.isfinite(got).all()
    f32 = lambda v: v.astype(np.float32).astype(np.float64)
    x32, y32, t32 = f32(x), f32(y), f32(tau0)
    rel = lambda a, b: np.abs(a - b) / np.maximum(np.abs(b), 1e-30)
    assert rel(got[:, 0], F.kappa(x32, RC)).max() < 2e-3
    assert rel(got[x32 > 0, 1], F.f1(x32[x32 > 0])).max() < 1e-4
    t = F.moment_peak(y32, t32, RC)
    H = lambda t: F.ein_rc(t, RC) / F.kappa(t, RC)
    assert np.median(rel(got[:, 2], t)) < 1e-4           # t ill-conditioned where H saturates:
    assert rel(H(got[:, 2]), y32).max() < 0.01           # what it keeps (the opacity integral)
    assert rel(got[:, 3], F.kappa(got[:, 2], RC)).max() < 3e-3


@pytest.mark.parametrize("footprint", ["box", "gauss"])
def test_footprint_pre_pass_equals_solving_it_per_corner(footprint):
    """The per-frame pre-pass (footprint.comp) gives the images of solving kernel_footprint in
    every quad corner and pixel (fp_ready off), for two-Gaussian kernels (their overlap term)
    in sorted, oit and hybrid, natively and supersampled."""
    gs = probe_set(seed=9)
    gs = GaussianSet(gs.mean, gs.frame, gs.scale, gs.mass, gs.colour,
                     impulse=np.repeat(np.arange(len(gs) // 2), 2))
    r = Renderer(gs, CAM, BG)
    assert r.group == 2
    got = {(m, n): r.render(m, footprint=footprint, supersample=n, measured=False)
           for m in ("sorted", "oit", "hybrid") for n in (1, 2)}
    assert r.buffers["footprints"].size == 16 * len(gs)

    def off(prog, gauss=None, name=None):
        if "fp_ready" in prog:
            prog["fp_ready"].value = False
    r.footprint_pass = off
    for (m, n), img in got.items():
        want = r.render(m, footprint=footprint, supersample=n, measured=False)
        assert np.isfinite(img).all() and np.abs(img - want).max() < 1e-5, (m, n)
        assert np.abs(want[..., 3]).max() > 0.05
