"""Far from the world origin (inside the +-1e9 the scene format accepts) every realtime method
draws the image it draws at the origin: the GPU holds positions relative to the renderer's
anchor (the content's centre), the camera, lights and surfaces are moved into that frame in
float64 (renderer.py "Coordinates").

Measured (48x48, this 2-core CPU, llvmpipe): relative RMSE against the origin image at 1e6 and
1e8, unlit explicit kernels 0 to 1.5e-6 (before: 6.6 % at 1e6, every pixel wrong at 1e8); the
lit shot below the same order."""
import dataclasses

import numpy as np
import pytest

pytest.importorskip("moderngl")

from mi_shellnoise import scene as scene_mod  # noqa: E402
from mi_shellnoise.model.gaussian import GaussianSet  # noqa: E402
from realtime.renderer import METHODS, Renderer  # noqa: E402

OFFSETS = (1e6, 1e8)
DIRECTION = np.array([1.0, -0.7, 0.4])
TOL = 0.01                       # relative RMSE against the origin image

LIT = """
[shell]
truncation = 3.0
[[kernels.blob]]
scales = [0.06, 0.03, 0.02]
mass = 0.003
colour = [0.9, 0.6, 0.3]
[[kernels.blade]]
rotation = [90.0, 0.0, 0.0]
scales = [0.02, 0.08, 0.0]
mass = 0.02
colour = [0.3, 0.8, 0.2]
[[impulse]]
position = [{x0}, {y1}, {z0}]
kernel = "blob"
[[impulse]]
position = [{x1}, {y1}, {z1}]
rotation = [0.0, 30.0, 20.0]
kernel = "blade"
[[impulse]]
position = [{x2}, {y2}, {z0}]
rotation = [20.0, 0.0, 10.0]
kernel = "blob"
[[object]]
name = "floor"
shape = "plane"
size = [3.0, 3.0]
translate = [{x0}, {y0}, {z0}]
bsdf = {{ type = "diffuse", reflectance = [0.5, 0.45, 0.4] }}
[environment]
type = "constant"
radiance = [0.2, 0.25, 0.3]
[[light]]
type = "directional"
direction = [0.4, -0.8, -0.3]
irradiance = [2.0, 1.9, 1.7]
[[light]]
type = "point"
position = [{lx}, {ly}, {lz}]
intensity = [0.5, 0.5, 0.5]
[material]
albedo = [0.8, 0.8, 0.8]
[camera]
origin = [{cx}, {cy}, {cz}]
target = [{x0}, {y1}, {z0}]
fov_y = 40.0
resolution = [40, 40]
"""


def lit_scene(off):
    x, y, z = (float(v) for v in off)
    return scene_mod.loads(LIT.format(
        x0=x, x1=x + 0.2, x2=x - 0.25, y0=y, y1=y + 0.12, y2=y + 0.2, z0=z, z1=z + 0.1,
        lx=x + 0.5, ly=y + 1.0, lz=z + 0.6, cx=x + 0.3, cy=y + 0.6, cz=z + 1.4))


def rel_rmse(a, b):
    return float(np.sqrt(((a - b) ** 2).mean()) / np.sqrt((b ** 2).mean()))


def frames(r):
    return {m: r.render(m) for m in METHODS}


def shifted(gs, off):
    return GaussianSet(gs.mean + off, gs.frame, gs.scale, gs.mass, gs.colour, gs.truncation,
                       gs.impulse)


def test_explicit_kernels_far_from_the_origin():
    sc = scene_mod.load(scene_mod.example_scene("explicit")).with_camera(resolution=(48, 48))
    gs, cam = sc.noise().explicit, sc.camera
    base = frames(Renderer(gs, cam, sc.background))
    for D in OFFSETS:
        off = DIRECTION * D
        c2 = dataclasses.replace(cam, origin=tuple(np.asarray(cam.origin) + off),
                                 target=tuple(np.asarray(cam.target) + off))
        r = Renderer(shifted(gs, off), c2, sc.background)
        for m, img in frames(r).items():
            assert np.isfinite(img).all()
            assert rel_rmse(img, base[m]) < TOL, (D, m, rel_rmse(img, base[m]))


def test_lit_shot_far_from_the_origin():
    sc0 = lit_scene(np.zeros(3))
    r0 = Renderer(sc0.noise(), sc0.camera, sc0.background, shot=sc0)
    base = frames(r0)
    assert base["sorted"][..., 3].max() > 0.3
    for D in OFFSETS:
        sc = lit_scene(DIRECTION * D)
        r = Renderer(sc.noise(), sc.camera, sc.background, shot=sc)
        for m, img in frames(r).items():
            assert np.isfinite(img).all()
            assert rel_rmse(img, base[m]) < TOL, (D, m, rel_rmse(img, base[m]))


def test_gpu_shell_far_from_the_origin():
    """A shell translated by 1e8 (its own impulses: the hash keys on the cell): the GPU's
    impulses equal numpy's float64 ones to 1e-4 h, and its frame equals the one of numpy's
    Gaussians uploaded as an explicit set."""
    text = open(scene_mod.example_scene("grass")).read().replace(
        'divisions = 8', 'divisions = 2\ntranslate = [1.0e8, -3.0e7, 2.0e7]').replace(
        'size = [4.0, 4.0]', 'size = [0.6, 0.6]')
    text = text.replace('origin = [0.0, 0.55, 2.3]', 'origin = [1.0e8, -2.999999945e7, 2.00000006e7]')
    text = text.replace('target = [0.0, 0.0, 0.0]', 'target = [1.0e8, -3.0e7, 2.0e7]')
    sc = scene_mod.loads(text).with_camera(resolution=(48, 48))
    nz = sc.noise()
    r = Renderer(nz, sc.camera, sc.background)
    got, want = r.generator.read_impulses(), nz.impulses()
    assert len(want) > 100
    assert np.array_equal(got["cell"], want.cell)
    assert np.abs(got["position"] - want.position).max() < 1e-4 * nz.h
    a = r.render("sorted")
    b = Renderer(nz.gaussians(), sc.camera, sc.background).render("sorted")
    assert a[..., 3].max() > 0.3 and np.abs(a - b).max() < 2e-3


def test_camera_moving_far_re_anchors():
    """Two copies of the explicit kernels 1e6 apart: a renderer made looking at the first,
    then moved to the second (set_camera), draws the second as a renderer made there does
    (the anchor follows the camera: renderer.ANCHOR_SLACK)."""
    sc = scene_mod.load(scene_mod.example_scene("explicit")).with_camera(resolution=(40, 40))
    gs, cam = sc.noise().explicit, sc.camera
    off = DIRECTION * 1e6
    both = GaussianSet(np.concatenate([gs.mean, gs.mean + off]), np.concatenate([gs.frame] * 2),
                       np.concatenate([gs.scale] * 2), np.concatenate([gs.mass] * 2),
                       np.concatenate([gs.colour] * 2), gs.truncation)
    far = dataclasses.replace(cam, origin=tuple(np.asarray(cam.origin) + off),
                              target=tuple(np.asarray(cam.target) + off))
    r = Renderer(both, cam, sc.background)
    near_anchor = r.anchor.copy()
    r.render("sorted")
    r.set_camera(far)
    moved = r.render("sorted")
    assert np.abs(r.anchor - near_anchor).max() > 1e5
    want = Renderer(gs, cam, sc.background).render("sorted")
    assert rel_rmse(moved, want) < TOL, rel_rmse(moved, want)
