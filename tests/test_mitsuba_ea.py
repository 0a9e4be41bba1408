"""The exact emission-absorption tracer and the ``shellnoise_ea`` integrator vs the oracle."""
import numpy as np
import pytest

import mi_shellnoise.mitsuba
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")
mi_shellnoise.mitsuba.register()

from mi_shellnoise.camera import Camera  # noqa: E402
from mi_shellnoise.model import oracle  # noqa: E402
from mi_shellnoise.model.gaussian import GaussianSet  # noqa: E402
from mi_shellnoise.mitsuba.data import build_tracer  # noqa: E402
from mi_shellnoise.mitsuba.render import render  # noqa: E402


def make_set(kind, rng, n=30):
    R = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0]
    sc = rng.uniform(0.05, 0.2, (n, 3))
    mean = rng.uniform(-0.5, 0.5, (n, 3))
    if kind == "isolated":
        mean = np.stack(np.meshgrid(*[np.linspace(-0.6, 0.6, 3)] * 2, [0.0]), -1).reshape(-1, 3)
        n = len(mean)
        R, sc = R[:n], sc[:n] * 0.5
    if kind == "flat":
        sc[:, 2] = 0.0
    if kind == "overlapping":
        sc[: n // 3, 2] = 0.0
    return GaussianSet(mean, R, sc, rng.uniform(0.05, 0.3, n), rng.uniform(0, 1, (n, 3)))


def rays(n, rng, o=(0.1, 0.2, 3.0), spread=0.12):
    d = rng.normal(size=(n, 3)) * spread + [0, 0, -1]
    return np.asarray(o, float), d / np.linalg.norm(d, axis=1, keepdims=True)


def trace(tr, o, d, spp, seed=0):
    M = len(d)
    s = mi.load_dict({"type": "independent"})
    s.seed(seed, M * spp)
    oo = mi.Point3f(*[np.full(M * spp, v, np.float32) for v in np.broadcast_to(o, 3)])
    dd = mi.Vector3f(*[np.repeat(d[:, k], spp).astype(np.float32) for k in range(3)])
    L, T, _, _ = tr.radiance(oo, dd, mi.Float(np.inf), s)
    return np.array(L).T.reshape(M, spp, 3), np.array(T).reshape(M, spp)


@pytest.mark.parametrize("kind", ["isolated", "overlapping", "flat", "volumetric"])
def test_unbiased_and_exact_transmittance(kind):
    """Per ray: T equals the oracle's to float32 precision at 1 spp; the mean radiance over
    256 spp is within its Monte Carlo error of the oracle: with the pooled variance
    v = mean_rays(sd^2) (sd: sample standard error), E[mean((est - ref)^2)] = v exactly when
    unbiased, so mean z^2 ~ 1 (bound 1.6); per ray |z| < 6 with sd floored at 0.3 sqrt(v)
    (rare events, e.g. a sheet seen through a 0.997-opaque one, can be absent from 256 spp)."""
    rng = np.random.default_rng(7)
    gs = make_set(kind, rng)
    tr = build_tracer(gs)
    o, d = rays(48, rng)
    ref = [oracle.ray_radiance(gs, o, di) for di in d]
    Lr, Tr = np.array([r[0] for r in ref]), np.array([r[1] for r in ref])
    L, T = trace(tr, o, d, 256)
    assert np.all(np.isfinite(L)) and np.all(np.isfinite(T))
    assert np.abs(T - Tr[:, None]).max() < 2e-6                 # exact, no variance
    assert np.ptp(T, axis=1).max() < 1e-6
    est, sd = L.mean(1), L.std(1) / np.sqrt(L.shape[1])
    v = np.mean(sd ** 2) + (1e-5 * np.abs(Lr).mean()) ** 2      # + float32 rounding
    zp = (est - Lr) / np.sqrt(v)
    z = (est - Lr) / np.sqrt(np.maximum(sd ** 2, 0.09 * v))
    assert np.mean(zp ** 2) < 1.6 and np.abs(z).max() < 6, (np.mean(zp ** 2), np.abs(z).max())
    # each sample is (1 - T) times a mean of the Gaussians' colours (no background here)
    lo, hi = gs.colour.min(0), gs.colour.max(0)
    a = 1 - T[..., None]
    assert np.all(L >= a * lo - 1e-5) and np.all(L <= a * hi + 1e-5)
    assert (Tr < 0.9).mean() > 0.2          # the rays do see the noise


def test_single_colour_has_zero_variance():
    rng = np.random.default_rng(2)
    gs = make_set("overlapping", rng)
    gs.colour[:] = (0.2, 0.5, 0.9)
    o, d = rays(32, rng)
    L, _ = trace(build_tracer(gs), o, d, 16)
    Lr = np.array([oracle.ray_radiance(gs, o, di)[0] for di in d])
    assert np.abs(L - Lr[:, None]).max() < 1e-5


def test_cell_factor_changes_nothing_but_speed():
    rng = np.random.default_rng(4)
    gs = make_set("overlapping", rng)
    o, d = rays(32, rng)
    T1 = trace(build_tracer(gs, cell_factor=0.3), o, d, 1)[1]
    T2 = trace(build_tracer(gs, cell_factor=3.0), o, d, 1)[1]
    assert np.abs(T1 - T2).max() < 2e-6


def test_hard_cases_finite():
    """Flat kernels at grazing rays (1e-6 rad and exactly in-plane), condition number 1e8,
    kernels 1e5 from the origin (centre shift), optical depth > 100, camera inside."""
    rng = np.random.default_rng(5)
    n = 20
    R = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0]
    sheets = GaussianSet(rng.uniform(-0.3, 0.3, (n, 3)) * [1, 1, 0], np.eye(3)[None].repeat(n, 0),
                         np.c_[rng.uniform(0.05, 0.2, (n, 2)), np.zeros(n)], np.ones(n),
                         rng.uniform(0, 1, (n, 3)))
    for ang in (1e-6, 0.0, 1e-3):
        d = np.array([[np.cos(ang), 0.0, -np.sin(ang)], [np.cos(ang), 1e-7, np.sin(ang)]])
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        L, T = trace(build_tracer(sheets), np.array([-2.0, 0.01, 0.0]), d, 4)
        assert np.all(np.isfinite(L)) and np.all(np.isfinite(T)) and np.all(L >= 0)
    sc = np.c_[np.full(n, 0.1), np.full(n, 0.1), np.full(n, 0.1 / 1e4)]        # cond 1e8
    cond = GaussianSet(rng.uniform(-0.3, 0.3, (n, 3)), R, sc, np.ones(n), np.ones((n, 3)))
    dense = GaussianSet(rng.uniform(-0.1, 0.1, (n, 3)), R, np.full((n, 3), 0.1),
                        np.full(n, 50.0), np.ones((n, 3)))                    # tau >> 100
    far = GaussianSet(cond.mean + 1e5, R, np.full((n, 3), 0.1), np.ones(n), np.ones((n, 3)))
    for gs, centre in ((cond, 0.0), (dense, 0.0), (far, 1e5)):
        tr = build_tracer(gs, centre=np.full(3, centre))
        for o in ((0.0, 0.0, 3.0), (0.0, 0.0, 0.0)):                         # outside, inside
            _, d = rays(32, rng, o, spread=0.5)
            L, T = trace(tr, np.asarray(o), d, 4)
            assert np.all(np.isfinite(L)) and np.all(np.isfinite(T))
            assert np.all(L >= 0) and np.all((T >= 0) & (T <= 1))
    L, T = trace(build_tracer(dense), np.array([0.0, 0, 3]), np.array([[0.0, 0, -1]]), 4)
    assert T.max() < 1e-30 and np.all(np.abs(L - 1) < 1e-5)


def test_integrator_image_matches_oracle():
    """The plugin through Mitsuba's sensor: camera convention and box pixel filter. Single
    Monte Carlo error (colour mixing + pixel anti-aliasing) measured here: relative RMSE 1.4%,
    0.76%, 0.34% at 256, 1024, 4096 spp against the oracle's 16x16 box grid (1/sqrt(spp), no
    bias floor; the 8x8 grid itself is 0.17% off). Bound at 1024 spp: 1.5%."""
    rng = np.random.default_rng(1)
    gs = make_set("overlapping", rng)
    gs.mean[:] += (0.3, 0.2, 0.0)
    cam = Camera(resolution=(20, 12))
    integ = mi.load_dict({"type": "shellnoise_ea", "background": mi.ScalarColor3f(0.1, 0.2, 0.3)})
    integ.set_gaussians(gs)
    img = render(integ, cam, spp=1024)
    ref = oracle.render(gs, cam, background=(0.1, 0.2, 0.3), spp_grid=8)
    assert np.all(np.isfinite(img))
    rel = np.sqrt(np.mean((img - ref) ** 2)) / ref.mean()
    assert rel < 0.015, rel


def test_sheet_on_grid_faces_exact():
    """A lone sheet (zero-thickness support box) and rays that end the grid walk at it:
    padding of the boxes keeps its jump inside a listed segment (regression: T was random)."""
    gs = GaussianSet([[0, 0, 0]], [np.eye(3)], [[0.5, 0.5, 0.0]], [1.0], [[1, 1, 1]])
    rng = np.random.default_rng(0)
    o, d = rays(64, rng, o=(0.0, 0.0, 3.0), spread=0.01)
    Tr = np.array([oracle.ray_radiance(gs, o, di)[1] for di in d])
    for cf in (1.0, 0.37):
        _, T = trace(build_tracer(gs, cell_factor=cf), o, d, 2)
        assert np.abs(T - Tr[:, None]).max() < 2e-6


def test_plugins_load_from_xml_and_dict(tmp_path):
    """Registered types are usable from XML (filename = a scene TOML) and from load_dict."""
    from mi_shellnoise import scene as scene_mod
    path = scene_mod.example_scene("explicit")
    integ = mi.load_string(f'<integrator version="3.0.0" type="shellnoise_ea">'
                           f'<string name="filename" value="{path}"/>'
                           f'<rgb name="background" value="0.1, 0.2, 0.3"/></integrator>')
    assert integ.tracer.rec.count == 8 and integ.background == pytest.approx([0.1, 0.2, 0.3])
    lit = mi.load_dict({"type": "shellnoise_lit", "filename": path, "phase": "hg", "g": 0.3})
    assert lit.phase.kind == "hg" and lit.tracer.rec.count == 8
