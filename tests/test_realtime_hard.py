"""Hard cases of the realtime renderers: no NaN/inf, and the stated behaviour, for edge-on
sheets, kernels crossing or behind the camera plane, sub-pixel kernels (EWA low-pass), a
million kernels on one pixel, and depths from 1e-3 to 1e4."""
import numpy as np
import pytest

from mi_shellnoise.camera import Camera
from mi_shellnoise.model import oracle
from mi_shellnoise.model.gaussian import GaussianSet, along_ray

pytest.importorskip("moderngl")
from realtime.renderer import METHODS, Renderer  # noqa: E402

BG = (0.2, 0.3, 0.4)


def all_methods(r, **knobs):
    out = {}
    for m in METHODS:
        k = dict(knobs)
        if m == "raymarch":
            k.setdefault("step", 0.01)
            k.pop("footprint", None)
        out[m] = r.render(m, measured=False, **k)   # the code's filter: exactness is stated for it
        assert np.isfinite(out[m]).all(), m
        assert out[m][..., 3].min() >= 0 and out[m][..., 3].max() <= 1 + 1e-6, m
    return out


@pytest.mark.parametrize("lowpass,footprint", [(0.0, "box"), (0.3, "depth"), (None, "box"),
                                               (None, "gauss")])
def test_edge_on_sheets(lowpass, footprint):
    """Sheets whose plane holds the camera: rays inside the sheet saturate to opacity 1 (no
    filter); filtering the optical depth makes the sheet a one-pixel line; the pixel footprint
    (box, gauss) gives it its pixel-averaged coverage, 0: no ray of positive measure meets it."""
    cam = Camera(origin=(0, 0, 3), resolution=(33, 33))     # odd: a pixel row on the axis
    frames = [np.eye(3), np.array([[1, 0, 0], [0, 0, 1], [0, 1, 0]], float)]
    gs = GaussianSet([[0, 0, -1.0], [0.3, 0, 0]], frames, [[0.3, 0.3, 0], [0.2, 0.2, 0]],
                     [0.05, 0.05], [[1, 0, 0], [0, 1, 0]])
    imgs = all_methods(Renderer(gs, cam, BG), lowpass=lowpass, footprint=footprint)
    a = imgs["sorted"][..., 3]
    if lowpass == 0:                         # the centre row lies in the xz sheet: opaque
        assert a[16, 12:23].min() > 0.99
        pix = [(16, 16), (12, 16), (20, 16), (16, 12)]
        ref = oracle.render(gs, cam, BG, pixels=pix)
        got = imgs["sorted"][[p[1] for p in pix], [p[0] for p in pix], :3]
        assert np.abs(got - ref).max() < 1e-4
    elif footprint == "depth":               # a line of finite opacity, one pixel wide
        assert a[16, 14:22].min() > 0.05 and a[14, 18] < 0.5 * a[16, 18]
    else:                 # the edge-on sheet adds nothing to the face-on one behind it
        alone = Renderer(gs.subset([0]), cam, BG).render("sorted", footprint=footprint)[..., 3]
        assert np.abs(a - alone).max() < 1e-6 and a[12:21, 12:21].min() > 0.01


def test_kernels_crossing_and_behind_the_camera():
    """The camera inside a big Gaussian (full-viewport quad, integral from t = 0) and one
    behind it (nothing): sorted equals the oracle to 1e-4."""
    cam = Camera(origin=(0, 0, 0.5), resolution=(24, 20))
    gs = GaussianSet([[0, 0, 0.3], [0.1, 0, 1.5], [0.2, 0.1, -1.0]], np.tile(np.eye(3), (3, 1, 1)),
                     [[0.6, 0.5, 0.4], [0.2, 0.2, 0.2], [0.1, 0.1, 0.1]], [0.2, 0.5, 0.01],
                     [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]])
    imgs = all_methods(Renderer(gs, cam, BG), lowpass=0.0)
    ref = oracle.render(gs, cam, BG)
    assert np.abs(imgs["sorted"][..., :3] - ref).max() < 1e-4
    assert np.abs(imgs["oit"][..., 3] - imgs["sorted"][..., 3]).max() < 1e-5


def subpixel_set(offset, n=30, sigma_px=0.05):
    """n kernels on a jittered grid, sigma = sigma_px pixels at distance 4, shifted by offset."""
    rng = np.random.default_rng(5)
    px = 2 * 4 * np.tan(np.radians(20)) / 64
    pos = np.column_stack([rng.uniform(-1, 1, (n, 2)), np.zeros(n)]) + [offset * px, 0, 0]
    return GaussianSet(pos, np.tile(np.eye(3), (n, 1, 1)), np.full((n, 3), sigma_px * px),
                       np.full(n, 1e-5), np.ones((n, 3)))


def test_subpixel_kernels_neither_vanish_nor_flicker():
    """0.05 px kernels: without the filter almost all vanish between pixel centres; filtering
    the optical depth by 0.3 px^2 keeps the image's total optical depth within 1.5 % of the
    kernels' mass under sub-pixel motion (the filter's Poisson-sum ripple is
    2 exp(-2 pi^2 0.3) = 0.5 %); the pixel box (default) keeps their total opacity integral
    (these are faint: optical depth 0.31, opacity integral 0.93 of the mass) within 3 %."""
    cam = Camera(origin=(0, 0, 4), resolution=(64, 64))
    from scipy.stats import chi2
    from realtime import footprint as F
    totals, raw, boxed = [], [], []
    for off in np.linspace(0, 1, 5):
        gs = subpixel_set(off)
        v = gs.mean - np.asarray(cam.origin)
        r2, cos = np.sum(v ** 2, 1), -v[:, 2] / np.linalg.norm(v, axis=1)
        px_area = (2 * np.tan(np.radians(20)) / 64) ** 2 * cos ** 3 * r2   # perpendicular area
        want = np.sum(chi2.cdf(9, 3) * gs.mass / px_area)
        tau0 = gs.mass / (2 * np.pi * gs.scale[:, 0] ** 2)
        cover = np.sum(gs.mass / tau0 * F.ein_rc(tau0, gs.truncation) / px_area)
        r = Renderer(gs, cam)
        for m in ("sorted", "oit"):
            a = r.render(m, lowpass=0.3, footprint="depth")[..., 3].astype(np.float64)
            totals.append(-np.log1p(-a).sum() / want)
            boxed.append(r.render(m, footprint="box", ns=0)[..., 3].astype(np.float64).sum()
                         / cover)
        raw.append(-np.log1p(-r.render("sorted", lowpass=0.0)[..., 3].astype(np.float64)).sum() / want)
    assert np.abs(np.array(totals) - 1).max() < 0.015, totals
    assert np.abs(np.array(boxed) - 1).max() < 0.03, boxed
    assert min(raw) < 0.5, raw                                 # unfiltered: they vanish


@pytest.mark.parametrize("tau_each", [1e-5, pytest.param(10.0, marks=pytest.mark.slow)])
def test_a_million_kernels_on_one_pixel(tau_each):
    """2^20 Gaussians on a one-pixel image (float32 targets, optical-depth revealage, weights
    <= 3e3): no overflow. Stated precision: float32 blending rounds every addition, so sum tau
    carries up to n 2^-24 relative error in the worst case; measured 0.6 % at n = 2^20 and
    tau = 1e-5 each (bound tested: 2 %). Equal colours: WBOIT's colour mix is exact; sorted
    "over" blending of 2^20 layers drifts by 3e-3 in float32 (bound tested: 5e-3)."""
    n = 1 << 20
    cam = Camera(origin=(0, 0, 0), target=(0, 0, -1), resolution=(1, 1), fov_y_deg=1.0)
    z = -np.linspace(1.0, 2.0, n)
    sig = 0.02 * -z
    mass = tau_each * 2 * np.pi * sig ** 2 / 0.9889                   # line mass -> tau_each
    gs = GaussianSet(np.column_stack([np.zeros(n), np.zeros(n), z]), np.tile(np.eye(3), (n, 1, 1)),
                     np.repeat(sig[:, None], 3, 1), mass, np.tile([1.0, 0.5, 0.25], (n, 1)))
    tau = along_ray(gs, np.zeros(3), np.array([0, 0, -1.0])).optical_depth(0, np.inf).sum()
    T = np.exp(-tau)
    r = Renderer(gs, cam, BG)
    for m in ("oit", "sorted"):
        c = r.render(m, lowpass=0.0)[0, 0].astype(np.float64)
        assert np.isfinite(c).all(), m
        assert r.last_stats["fragments"] >= n
        if T > 1e-6:
            assert abs(np.log(1 - c[3]) + tau) < 0.02 * tau, (m, c[3], T)
        else:
            assert c[3] == 1.0
        want = np.array([1.0, 0.5, 0.25]) * (1 - T) + np.asarray(BG) * T
        assert np.abs(c[:3] - want).max() < 5e-3, (m, c[:3], want)


def test_depth_range_1e_minus3_to_1e4():
    """A 1e-4 kernel at distance 1e-3 and a 1e3 kernel at 1e4 in one frame: each pixel equals
    the oracle to 1e-4 (sorted, no filter); every method finite."""
    cam = Camera(origin=(0, 0, 0), target=(0, 0, -1), resolution=(32, 24), fov_y_deg=60)
    gs = GaussianSet([[-2e-4, 0, -1e-3], [3e3, 0, -1e4]], np.tile(np.eye(3), (2, 1, 1)),
                     [[1e-4, 1e-4, 1e-4], [1e3, 1e3, 1e3]], [2e-7, 2e7],
                     [[1, 0, 0], [0, 0, 1]])
    imgs = all_methods(Renderer(gs, cam, BG), lowpass=0.0, **{})
    ref = oracle.render(gs, cam, BG)
    assert np.abs(imgs["sorted"][..., :3] - ref).max() < 1e-4
    assert imgs["sorted"][..., 3].max() > 0.5 and ref[..., 0].max() > 0.5


def test_raymarch_marches_lists_longer_than_its_budget(monkeypatch):
    """Thousands of kernels in one cell (the hard cases' million on one pixel, scaled down):
    the cell's list is longer than a pass's loop budget, so each segment spans passes (split).
    With the budget cut to 100 iterations (each segment ~20 passes, many more passes than the
    ray has samples, which the unsplit bound assumed) the march finishes, finite, and equals
    the unsplit march and the float64 closed form of the same filtered Gaussians."""
    from realtime import footprint, raymarch
    from validation import hardcases
    hc = [h for h in hardcases.cases() if h.name == "million_one_pixel"][0]
    gs = hardcases._million_one_pixel(2000)
    r = Renderer(gs, hc.camera, hc.background)
    dilation = {"footprint": "depth", "lowpass": 0.3}        # the filter's closed form below
    full = r.render("raymarch", **dilation)
    assert not r.last_stats["passes"]["raymarch"]["split"]
    monkeypatch.setattr(raymarch, "BUDGET", 100)
    img = r.render("raymarch", **dilation)
    st = r.last_stats["passes"]["raymarch"]
    assert st["split"] and np.isfinite(img).all()
    n_samples = float(np.linalg.norm(r.grid.dims * r.grid.c)) / st["step"] + 2
    assert st["passes"] > n_samples + 1                 # the old bound, passed
    assert np.abs(img - full).max() < 1e-4
    # float64: each Gaussian dilated by the filter (0.3 px^2 at its depth)
    sg = footprint.filter_sigma(hc.camera, gs.mean, dilation["lowpass"])
    dil = GaussianSet(gs.mean, gs.frame, np.sqrt(gs.scale ** 2 + sg[:, None] ** 2), gs.mass,
                      gs.colour)
    want = hardcases.closed_form_one_colour(dil, hc.camera, hc.background)
    assert np.abs(img[..., :3] - want).max() < 0.01, np.abs(img[..., :3] - want).max()


def test_raymarch_refuses_more_gaussians_than_its_list_budget(monkeypatch):
    """More Gaussians than list entries (each takes one at least): a clear refusal, not a cell
    side coarsened forever."""
    from validation import hardcases
    from realtime import raymarch
    hc = [h for h in hardcases.cases() if h.name == "million_one_pixel"][0]
    gs = hardcases._million_one_pixel(300)
    r = Renderer(gs, hc.camera, hc.background)
    monkeypatch.setattr(raymarch, "MAX_ENTRIES", 200)
    with pytest.raises(ValueError, match="raymarch: 300 Gaussians exceed"):
        r.render("raymarch")
    monkeypatch.setattr(raymarch, "MAX_ENTRIES", 1 << 24)
    assert np.isfinite(r.render("raymarch")).all()
