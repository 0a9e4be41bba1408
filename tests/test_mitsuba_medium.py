"""The ``shellnoise`` medium in Mitsuba's ``volpath`` against ``shellnoise_lit``, and its clear
refusal of flat kernels."""
import numpy as np
import pytest

import mi_shellnoise.mitsuba
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")
mi_shellnoise.mitsuba.register()

from mi_shellnoise.camera import Camera  # noqa: E402
from mi_shellnoise.model import gaussian  # noqa: E402
from mi_shellnoise.model.gaussian import GaussianSet  # noqa: E402
from mi_shellnoise.mitsuba import FlatKernelError  # noqa: E402
from mi_shellnoise.mitsuba.render import medium_box, render  # noqa: E402


def blobs(n=25, seed=3):
    rng = np.random.default_rng(seed)
    return GaussianSet(rng.uniform(-0.35, 0.35, (n, 3)),
                       np.linalg.qr(rng.normal(size=(n, 3, 3)))[0],
                       rng.uniform(0.06, 0.15, (n, 3)), rng.uniform(0.02, 0.06, n),
                       rng.uniform(0.4, 1.0, (n, 3)))


SUN = {"sun": {"type": "directional", "direction": [-0.4, -1.0, -0.3],
               "irradiance": {"type": "rgb", "value": [2.0, 2.0, 2.0]}}}


def test_noise_at_matches_numpy():
    gs = blobs()
    med = mi.load_dict({"type": "shellnoise"})
    med.set_gaussians(gs)
    rng = np.random.default_rng(0)
    x = gs.mean[rng.integers(0, len(gs), 400)] + rng.normal(0, 0.08, (400, 3))
    na, rgb = med.tracer.noise_at(mi.Point3f(*x.T.astype(np.float32)))
    ref = gaussian.n_a(gs, x)
    assert np.abs(np.array(na) - ref).max() < 1e-4 * ref.max()
    ok = ref > 1e-3 * ref.max()
    assert np.abs(np.array(rgb).T[ok] - gaussian.n_rgb(gs, x)[ok]).max() < 1e-3
    assert med.majorant >= ref.max()


def test_volpath_medium_matches_lit_integrator():
    """Single scattering (max_depth 2, isotropic): volpath + shellnoise medium (delta tracking,
    Monte Carlo transmittance) against shellnoise_lit (exact transmittance); relative RMSE of
    the image means over 6x6 pixel blocks within 5%. Measured Monte Carlo error of one image
    (3x3 blocks, 256 spp): volpath 2.7% in 8.9 s, shellnoise_lit 1.1% in 0.37 s; expected
    here about 2% in all."""
    gs = blobs()
    cam = Camera(origin=(0, 0, 2.5), resolution=(24, 24), fov_y_deg=30)
    med = mi.load_dict({"type": "shellnoise", "albedo": mi.ScalarColor3f(0.9, 0.9, 0.9)})
    med.set_gaussians(gs)
    vp = mi.load_dict({"type": "volpath", "max_depth": 2})
    a = render(vp, cam, spp=192, extra=dict(SUN, box=medium_box(med, med.bbox_lo, med.bbox_hi)))
    lit = mi.load_dict({"type": "shellnoise_lit", "albedo": mi.ScalarColor3f(0.9, 0.9, 0.9),
                        "max_depth": 2})
    lit.set_gaussians(gs)
    b = render(lit, cam, spp=128, extra=SUN)
    assert np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and b.mean() > 1e-3
    blk = lambda im: im.reshape(4, 6, 4, 6, 3).mean((1, 3))  # noqa: E731
    rel = np.sqrt(np.mean((blk(a) - blk(b)) ** 2)) / blk(b).mean()
    assert rel < 0.05, rel


def test_flat_kernels_refused():
    """A scene object may hold sheets (shellnoise_path traces them); volpath cannot, so the
    medium check (and --method medium) refuses them with the count."""
    gs = blobs()
    gs.scale[3, 2] = 0.0
    med = mi.load_dict({"type": "shellnoise"})
    med.set_gaussians(gs)
    assert med.flat_count == 1
    with pytest.raises(FlatKernelError, match="flat kernels: 1 of 25"):
        med.check_volumetric()


def test_on_the_fly_impulses_lookup_renders_like_the_grid(tmp_path):
    """lookup = "impulses" (DeviceShell: impulses generated per lookup) and the default grid
    lookup give the same medium: the same sigma_t at points and, with the same seed, the same
    volpath image up to float32 rounding."""
    from mi_shellnoise import scene as S
    text = """
[mesh]
shape = "sphere"
radius = 0.3
subdivisions = 2
[shell]
cell_size = 0.08
impulses_per_cell = 2.0
seed = 3
[[shell.kernel]]
offset = [0.0, 0.0, 0.02]
scales = [0.008, 0.008, 0.016]
mass = 0.002
colour = [0.8, 0.5, 0.3]
[camera]
origin = [0.0, 0.0, 1.4]
fov_y = 40.0
resolution = [16, 16]
"""
    path = tmp_path / "s.toml"
    path.write_text(text)
    sn = S.load(str(path)).noise()
    gs = sn.gaussians()
    grid = mi.load_dict({"type": "shellnoise", "filename": str(path)})
    fly = mi.load_dict({"type": "shellnoise", "filename": str(path), "lookup": "impulses"})
    assert fly.shell is not None and fly.tracer is None and "cells=" in fly.to_string()
    assert fly.majorant == grid.majorant and fly.bbox_lo == grid.bbox_lo
    rng = np.random.default_rng(1)
    x = gs.mean[rng.integers(0, len(gs), 300)] + rng.normal(0, 0.01, (300, 3))
    p = mi.Point3f(*x.T.astype(np.float32))
    a, b = np.array(grid.tracer.noise_at(p)[0]), np.array(fly.shell.noise_at(p)[0])
    ref = gaussian.n_a(gs, x)
    assert (ref > 0).mean() > 0.5 and np.abs(a - b).max() < 1e-4 * ref.max()
    cam = S.load(str(path)).camera
    imgs = []
    for med in (grid, fly):
        vp = mi.load_dict({"type": "volpath", "max_depth": 2})
        imgs.append(render(vp, cam, spp=8, extra=dict(SUN, box=medium_box(med, med.bbox_lo,
                                                                          med.bbox_hi))))
    assert imgs[0].mean() > 1e-3 and np.all(np.isfinite(imgs[1]))
    assert np.abs(imgs[0] - imgs[1]).mean() < 1e-3 * imgs[0].mean() + 1e-6
    with pytest.raises((ValueError, RuntimeError), match="lookup must be"):   # Mitsuba wraps it
        mi.load_dict({"type": "shellnoise", "lookup": "voxels"})


MEDIUM_SCENE = """
[[kernels.puff]]
scales = [0.12, 0.1, 0.14]
mass = 0.05
colour = [0.9, 0.6, 0.4]
[[impulse]]
position = [5.0, 0.0, 0.0]
kernel = "puff"
[[impulse]]
position = [5.2, 0.1, 0.05]
rotation = [0.0, 30.0, 20.0]
kernel = "puff"
[[light]]
type = "point"
position = [5.6, 0.8, 0.6]
intensity = [0.6, 0.6, 0.6]
[material]
albedo = [0.9, 0.9, 0.9]
phase = { type = "hg", g = 0.6 }
[camera]
origin = [5.1, 0.0, 1.3]
target = [5.1, 0.05, 0.0]
fov_y = 30.0
resolution = [12, 12]
[render]
background = [0.2, 0.3, 0.4]
max_depth = 2
"""


def test_method_medium_honours_phase_point_lights_and_background():
    """--method medium (volpath + the shellnoise medium) against the exact path / lit kernel
    on a scene 5 units from the origin with an hg phase (g 0.6), a point light and a
    backdrop: the medium used to ignore the phase (x3.3 at g 0.6), leave point lights
    unshifted (x0.09 here) and drop the backdrop; now they agree within noise."""
    from mi_shellnoise import scene as S
    from mi_shellnoise.mitsuba.reference import Reference
    sc = S.loads(MEDIUM_SCENE, "medium.toml")
    exact = Reference(sc, "path")
    assert exact.kernel == "lit"
    vp = Reference(sc, "medium")
    a = [exact.render(64, s) for s in (1, 2)]
    b = [vp.render(128, s) for s in (3, 4)]
    sa = 0.5 * np.sqrt(np.mean((a[0] - a[1]) ** 2))
    sb = 0.5 * np.sqrt(np.mean((b[0] - b[1]) ** 2))
    ma, mb = 0.5 * (a[0] + a[1]), 0.5 * (b[0] + b[1])
    rmse = np.sqrt(np.mean((ma - mb) ** 2))
    assert rmse < 1.6 * np.hypot(sa, sb), (rmse, sa, sb)
    assert abs(mb.mean() / ma.mean() - 1) < 0.02
    corner = ma[0, 0]                              # the backdrop, seen through nothing
    assert np.allclose(corner, [0.2, 0.3, 0.4], atol=1e-4) and np.allclose(mb[0, 0], corner,
                                                                          atol=0.02)
    assert np.abs(ma - corner).max() > 0.05          # the puffs are there
