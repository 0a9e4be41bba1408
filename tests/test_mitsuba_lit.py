"""``shellnoise_lit``: reduces to the EA integrator, single scattering vs closed forms, phase
functions normalized and sampled as they evaluate, multiple scattering finite and additive."""
import numpy as np
import pytest

import mi_shellnoise.mitsuba
import drjit as dr
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")
mi_shellnoise.mitsuba.register()

from mi_shellnoise.camera import Camera  # noqa: E402
from mi_shellnoise.model.gaussian import GaussianSet  # noqa: E402
from mi_shellnoise.mitsuba.phase import Phase  # noqa: E402
from mi_shellnoise.mitsuba.render import render  # noqa: E402

SHEET = GaussianSet([[0, 0, 0]], [np.eye(3)], [[0.5, 0.5, 0.0]], [1.0], [[1, 0.5, 0.25]])
TAU = 1.0 / (2 * np.pi * 0.25)                     # through the centre, normal incidence
CAM = Camera(origin=(0, 0, 3), target=(0, 0, 0), resolution=(5, 5), fov_y_deg=0.5)


def sun(direction, e=1.0):
    return {"sun": {"type": "directional", "direction": list(direction),
                    "irradiance": {"type": "rgb", "value": [e, e, e]}}}


def lit(gs=SHEET, **props):
    integ = mi.load_dict({"type": "shellnoise_lit", **props})
    integ.set_gaussians(gs)
    return integ


def test_no_light_is_the_ea_integrator():
    rng = np.random.default_rng(0)
    n = 20
    gs = GaussianSet(rng.uniform(-0.4, 0.4, (n, 3)), np.linalg.qr(rng.normal(size=(n, 3, 3)))[0],
                     rng.uniform(0.05, 0.2, (n, 3)), rng.uniform(0.05, 0.3, n),
                     rng.uniform(0, 1, (n, 3)))
    ea = mi.load_dict({"type": "shellnoise_ea"})
    ea.set_gaussians(gs)
    cam = Camera(resolution=(16, 12))
    a = render(ea, cam, spp=4, seed=3)
    b = render(lit(gs, albedo=mi.ScalarColor3f(0.8, 0.8, 0.8)), cam, spp=4, seed=3)
    assert np.array_equal(a, b)


@pytest.mark.parametrize("phase,expected", [
    ("isotropic", 1 / (4 * np.pi)),
    ("hg", (1 - 0.25) / (4 * np.pi * (1 + 0.5) ** 3)),          # g = 0.5, backscatter
])
def test_single_scattering_of_a_sheet(phase, expected):
    """Sheet seen head-on, light along the normal: the thin-slab limit of single scattering,
    front-lit (1 - e^-2tau) / 2 and back-lit tau e^-tau, times albedo c E p(light -> eye)."""
    for direction in ((0, 0, -1), (0, 0, 1)):
        img = render(lit(albedo=mi.ScalarColor3f(1, 1, 1), phase=phase, g=0.5), CAM, spp=16,
                     extra=sun(direction))
        slab = -np.expm1(-2 * TAU) / 2 if direction[2] < 0 else TAU * np.exp(-TAU)
        want = slab * np.array([1, 0.5, 0.25])
        if phase == "hg" and direction == (0, 0, 1):
            want = want * (1 - 0.25) / (1 + 0.25 - 2 * 0.5) ** 1.5 / (4 * np.pi)
        else:
            want = want * expected
        assert np.allclose(img[2, 2], want, rtol=2e-3), (phase, direction, img[2, 2], want)


def test_shadow_through_a_second_sheet():
    """Sheet 1 is out of the camera's view but on the light's path from sheet 0's centre:
    exact shadow transmittance exp(-tau_1) (no variance: one colour seen)."""
    d_light = np.array([-1.0, 0.0, -0.5]) / np.sqrt(1.25)          # direction of travel
    two = GaussianSet([[0, 0, 0], [1.0, 0, 0.5]], np.eye(3)[None].repeat(2, 0),
                      [[0.5, 0.5, 0.0], [0.25, 0.25, 0.0]], [1.0, 0.15], [[1, 1, 1], [1, 1, 1]])
    tau2 = 0.15 / (2 * np.pi * 0.0625) / abs(d_light[2])
    cam = Camera(origin=(0, 0, -3), target=(0, 0, 0), resolution=(5, 5), fov_y_deg=0.5)
    img = render(lit(two, albedo=mi.ScalarColor3f(1, 1, 1)), cam, spp=16, extra=sun(d_light))
    tl = TAU / abs(d_light[2])                     # sheet 0 along the light; back-lit from below
    slab = TAU * (np.exp(-tl) - np.exp(-TAU)) / (TAU - tl)
    want = slab * np.exp(-tau2) / (4 * np.pi)
    assert 0.3 < tau2 < 2
    assert np.allclose(img[2, 2], want, rtol=3e-3), (img[2, 2], want)


@pytest.mark.parametrize("phase", [Phase("isotropic"), Phase("hg", g=0.6), Phase("hg", g=-0.3),
                                   Phase("fibre", beta=0.3), Phase("fibre", beta=0.1)])
def test_phase_normalized_and_sampled_as_evaluated(phase):
    n = 1 << 18
    rng = np.random.default_rng(1)
    d = mi.Vector3f(*np.tile(np.array([0.3, -0.8, 0.52]) / np.linalg.norm([0.3, -0.8, 0.52]),
                             (n, 1)).T.astype(np.float32))
    t = mi.Vector3f(*np.tile([0.0, 0.6, 0.8], (n, 1)).T.astype(np.float32))
    u = rng.random((4, n)).astype(np.float32)
    # normalization: uniform sphere estimate of the integral of p
    w = mi.warp.square_to_uniform_sphere(mi.Point2f(u[0], u[1]))
    integral = np.mean(np.array(phase.eval(d, w, t))) * 4 * np.pi
    assert abs(integral - 1) < 0.02, integral
    # sampling: E_sample[g(w)] equals the integral of g p for g(w) = w.t and w.d
    ws, wgt, pdf = phase.sample(d, mi.Float(u[2]), mi.Float(u[3]), t)
    assert np.allclose(np.array(pdf), np.array(phase.eval(d, ws, t)), rtol=1e-5)
    adj = np.array(phase.eval(-ws, -d, t)) / np.array(pdf)      # the adjoint weight
    assert np.allclose(np.array(wgt), adj, rtol=1e-4)
    if phase.kind != "fibre":
        assert np.all(np.array(wgt) == 1.0)
    pw = np.array(phase.eval(d, w, t)) * 4 * np.pi
    for ax in (t, d):
        lhs = np.mean(np.array(dr.dot(ws, ax)))
        rhs = np.mean(np.array(dr.dot(w, ax)) * pw)
        assert abs(lhs - rhs) < 0.02, (lhs, rhs)
    assert np.allclose(np.linalg.norm(np.array(ws), axis=0), 1, atol=1e-5)


def test_multiple_scattering_adds_light_and_stays_finite():
    rng = np.random.default_rng(2)
    n = 60
    gs = GaussianSet(rng.uniform(-0.4, 0.4, (n, 3)), np.linalg.qr(rng.normal(size=(n, 3, 3)))[0],
                     rng.uniform(0.05, 0.2, (n, 3)) * np.r_[[1, 1, 0]] + [0, 0, 0.02],
                     rng.uniform(0.05, 0.3, n), rng.uniform(0.5, 1, (n, 3)))
    gs.scale[:20, 2] = 0.0
    cam = Camera(resolution=(16, 16))
    ex = sun((-0.3, -1.0, -0.2), 3.0)
    one = render(lit(gs, albedo=mi.ScalarColor3f(0.9, 0.9, 0.9), max_depth=2), cam, 64, 1,
                 extra=ex)
    many = render(lit(gs, albedo=mi.ScalarColor3f(0.9, 0.9, 0.9), max_depth=6, phase="fibre"),
                  cam, 64, 1, extra=ex)
    assert np.all(np.isfinite(one)) and np.all(np.isfinite(many))
    assert one.mean() > 0 and many.mean() > 0.0
    iso = render(lit(gs, albedo=mi.ScalarColor3f(0.9, 0.9, 0.9), max_depth=6), cam, 64, 1,
                 extra=ex)
    assert iso.mean() > one.mean() * 1.02          # the extra bounces add energy


@pytest.mark.parametrize("direction", [(0.3, 0.2, -1.0), (0.5, -0.1, 1.0)])
def test_sheet_is_the_limit_of_thin_volumes(direction):
    """Single scattering of a sheet equals that of the same Gaussian with sz = 1e-3 sx
    (front- and back-lit, oblique light) within 1% (Monte Carlo error at 256 spp ~0.3%)."""
    d = np.asarray(direction) / np.linalg.norm(direction)
    thin = GaussianSet([[0, 0, 0]], [np.eye(3)], [[0.5, 0.5, 0.0005]], [1.0], [[1, 1, 1]])
    a = render(lit(SHEET, albedo=mi.ScalarColor3f(1, 1, 1)), CAM, spp=16, extra=sun(d))
    b = render(lit(thin, albedo=mi.ScalarColor3f(1, 1, 1)), CAM, spp=256, extra=sun(d))
    assert np.allclose(a[2, 2, 0], b[2, 2, 0], rtol=1e-2), (a[2, 2], b[2, 2])
