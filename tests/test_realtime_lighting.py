"""Realtime lighting (realtime/lighting.py): surfaces, lit Gaussians, shadow maps, against closed
forms; an unlit scene renders exactly as before."""
import os

import numpy as np
import pytest

from mi_shellnoise import scene as S
from mi_shellnoise.camera import Camera
from mi_shellnoise.model.gaussian import GaussianSet

pytest.importorskip("moderngl")
from realtime import context  # noqa: E402
from realtime.lighting import sh9, sh_basis  # noqa: E402
from realtime.renderer import Renderer  # noqa: E402

SCENES = os.path.join(os.path.dirname(S.__file__), "scenes")

SHOT = """
[mesh]
shape = "plane"
size = [1.0, 1.0]
[shell]
cell_size = 0.5
impulses_per_cell = 1.0
[[shell.kernel]]
scales = [0.02, 0.02, 0.02]
mass = 0.001
colour = [1.0, 1.0, 1.0]
[camera]
origin = [0.0, 0.0, 4.0]
target = [0.0, 0.0, 0.0]
fov_y = 30.0
resolution = [32, 32]
"""
FLOOR = """
[[object]]
name = "wall"
shape = "plane"
size = [20.0, 20.0]
rotate = [90.0, 0.0, 0.0]
translate = [0.0, 0.0, {z}]
bsdf = {{ type = "diffuse", reflectance = [{rho}, {rho}, {rho}] }}
"""
SUN = """
[[light]]
type = "directional"
direction = [{dx}, {dy}, -1.0]
irradiance = [2.0, 2.0, 2.0]
"""


def one_gaussian(mass=1e-3, scale=0.05, z=0.0, colour=(1.0, 0.5, 0.25)):
    return GaussianSet([[0.0, 0.0, z]], np.eye(3)[None], [[scale, scale, scale]], [mass], [colour])


def render(text, gs, method="sorted", **kw):
    sc = S.loads(text, "shot.toml")
    r = Renderer(gs, sc.camera, sc.background, shot=sc, size=128, **kw)
    img = r.render(method, lowpass=0.0)
    assert np.isfinite(img).all() and img[..., :3].min() >= 0.0
    return img, r


def test_unlit_scene_is_unchanged():
    """No light, environment or surface: the shot changes nothing, byte for byte."""
    gs = one_gaussian(mass=3e-3)
    sc = S.loads(SHOT, "shot.toml")
    for m in ("sorted", "oit", "hybrid", "instancing"):
        a = Renderer(gs, sc.camera, (0.1, 0.2, 0.3)).render(m)
        r = Renderer(gs, sc.camera, (0.1, 0.2, 0.3), shot=sc)
        assert r.lighting is None
        assert np.array_equal(a, r.render(m))


def test_sh_projection_and_irradiance():
    """A constant environment: SH radiance L everywhere, the cosine lobe gives pi L."""
    class Const:
        def eval(self, d):
            return np.tile([0.5, 1.0, 2.0], (len(d), 1))
    c = sh9(Const())
    d = np.array([[0.0, 0.0, 1.0], [0.6, 0.8, 0.0]])
    assert np.allclose(sh_basis(d) @ c, [0.5, 1.0, 2.0], rtol=1e-3)
    k = np.array([np.pi] + [2 * np.pi / 3] * 3 + [np.pi / 4] * 5)
    assert np.allclose((sh_basis(d) * k) @ c, np.pi * np.array([0.5, 1.0, 2.0]), rtol=1e-3)


def test_surface_under_environment_and_sun():
    """Diffuse wall facing the camera: rho L under a constant environment (furnace-like), plus
    rho / pi E cos(theta) under a sun; nothing else."""
    env = '[environment]\ntype = "constant"\nradiance = [0.4, 0.4, 0.4]\n'
    gs = one_gaussian(mass=0.0)                                  # no noise at all
    img, _ = render(SHOT + FLOOR.format(z=-1.0, rho=0.5) + env, gs)
    assert np.allclose(img[..., :3], 0.5 * 0.4, rtol=2e-3)
    img, _ = render(SHOT + FLOOR.format(z=-1.0, rho=0.5) + SUN.format(dx=0.0, dy=-1.0), gs)
    cos = 1.0 / np.sqrt(2.0)
    assert np.allclose(img[..., :3], 0.5 / np.pi * 2.0 * cos, rtol=2e-3)


def test_lit_gaussian_matches_single_scattering():
    """A thin isolated Gaussian under a sun, isotropic phase: the pixel through its centre is
    albedo c E / (4 pi) (1 - e^-tau) up to its own shadow (T at its mean, tau_l / 2); single
    scattering (multiple off)."""
    text = SHOT + SUN.format(dx=0.0, dy=0.0) + "[material]\nalbedo = [0.8, 0.8, 0.8]\n"
    gs = one_gaussian(mass=2e-4, scale=0.05)
    img, r = render(text, gs, multiple=False)
    tau = 2e-4 / (2 * np.pi * 0.05 ** 2) * 0.9973      # line through the centre, r_c = 3
    c = np.array([1.0, 0.5, 0.25])
    alpha = img[15:17, 15:17, 3:]                      # the pixels' own opacity (< 1 - e^-tau)
    expect = 0.8 * c * 2.0 / (4 * np.pi) * alpha * np.exp(-tau / 2)
    centre = img[15:17, 15:17, :3]
    assert np.allclose(centre, expect, rtol=0.03), (centre, expect)


def test_surface_occludes_noise_behind_it_and_clips_crossing_kernels():
    """A Gaussian behind an opaque wall is hidden; one centred on the wall shows half of its
    optical depth along the ray (exact clip of the ray integral)."""
    wall = FLOOR.format(z=0.0, rho=0.0)
    for method in ("sorted", "oit", "hybrid", "raymarch"):
        img, _ = render(SHOT + wall, one_gaussian(mass=5e-3, z=-0.3), method)
        assert img[..., 3].max() < 1e-6, method
        img, _ = render(SHOT + wall, one_gaussian(mass=5e-3, z=0.0), method)
        full, _ = render(SHOT, one_gaussian(mass=5e-3, z=0.0), method)      # no wall
        tau = -np.log(1.0 - full[14:18, 14:18, 3])
        a, half = img[14:18, 14:18, 3], 1.0 - np.exp(-tau / 2)
        tol = 0.12 if method == "raymarch" else 0.02    # raymarch: its step lattice at the cut
        assert np.abs(a - half).max() < tol * half.max(), (method, a, half)


@pytest.mark.parametrize("deep", [True, False])
def test_noise_shadows_the_wall(deep):
    """A sheet of noise between the sun and a wall: the wall behind it receives E e^-tau,
    tau the sheet's optical depth along the light (closed form)."""
    n = 21
    xy = np.stack(np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n)), -1).reshape(-1, 2)
    mean = np.concatenate([xy, np.zeros((len(xy), 1))], 1)
    s = 0.1                                                    # spacing 0.1: a smooth slab
    mass = 0.002
    gs = GaussianSet(mean, np.tile(np.eye(3), (len(mean), 1, 1)), np.full((len(mean), 3), s),
                     np.full(len(mean), mass), np.ones((len(mean), 3)))
    text = SHOT.replace("[0.0, 0.0, 4.0]", "[0.0, 0.0, 6.0]").replace("fov_y = 30.0", "fov_y = 60.0") \
        + FLOOR.format(z=-1.0, rho=0.5) + SUN.format(dx=0.0, dy=0.0) + "[material]\nalbedo = [0, 0, 0]\n"
    sc = S.loads(text, "shot.toml")
    r = Renderer(gs, sc.camera, sc.background, shot=sc, size=256, deep=deep)
    behind = r.lighting.prepare(r, context.Timer(r.ctx))      # the wall's radiance alone
    tau = 0.9707 * mass / (0.1 * 0.1)        # areal density of the slab (r_c = 3 ball: 97.07 %)
    lit = 0.5 / np.pi * 2.0
    centre = behind[12:20, 12:20].mean()
    assert abs(centre - lit * np.exp(-tau)) < 0.05 * lit * np.exp(-tau), (centre, lit * np.exp(-tau))
    assert abs(behind[0, 0].mean() - lit) < 1e-3 * lit          # outside the slab's shadow


def test_grazing_and_degenerate_lights_stay_finite():
    """A sun at a 1e-6 grazing cosine, an environment of 1e-30, hg g = 0.99, a sheet and a
    Gaussian 1e-7 thick: every method finite, coverage in [0, 1], the wall at its closed form."""
    text = SHOT + FLOOR.format(z=-0.5, rho=0.7) + SUN.format(dx=1e6, dy=0.0) + \
        '[environment]\ntype = "constant"\nradiance = [1e-30, 0, 0]\n' + \
        "[material]\nalbedo = [1, 1, 1]\nphase = { type = \"hg\", g = 0.99 }\n"
    flat = GaussianSet([[0, 0, 0], [0.01, 0, 0]], np.tile(np.eye(3), (2, 1, 1)),
                       [[0.05, 0.05, 0.0], [1e-7, 0.05, 0.05]], [1e-2, 1.0], [[1, 1, 1]] * 2)
    # the wall away from the sheets: rho / pi x the sun's irradiance at its grazing cosine 1e-6
    wall = 0.7 / np.pi * 2.0 / np.hypot(1e6, 1.0)
    for m in ("sorted", "oit", "hybrid", "instancing", "raymarch"):
        img, r = render(text, flat, m)
        assert np.isfinite(img).all() and 0.0 <= img[..., 3].min() and img[..., 3].max() <= 1.0, m
        assert np.allclose(img[0, 0, :3], wall, rtol=1e-3), (m, img[0, 0], wall)
        r.release()


def test_viewer_lit_preview_follows_the_light_edit(tmp_path):
    """The viewer's live renderer is lit by the document's [[light]]; editing the light's
    direction (an undoable edit, saved with the scene) changes the preview; unlit is the
    noise alone."""
    from mi_shellnoise.viewer.edits import Document
    from mi_shellnoise.viewer.live import Live
    p = tmp_path / "shot.toml"
    p.write_text(SHOT + FLOOR.format(z=-1.0, rho=0.5) + SUN.format(dx=0.0, dy=-1.0))
    doc = Document(str(p))
    from realtime import context as ctxmod
    live = Live(doc, doc.scene.camera, ctxmod.create())
    a = live.render("sorted", doc.scene.camera)
    doc.set_light(0, direction=[0.0, 0.0, -1.0])
    live.sync()
    b = live.render("sorted", doc.scene.camera)
    wall = 0.5 / np.pi * 2.0                          # corners: the wall, no noise in front
    assert np.allclose(a[0, 0, :3], wall / np.sqrt(2), rtol=0.01)
    assert np.allclose(b[0, 0, :3], wall, rtol=0.01)
    assert "direction = [0.0, 0.0, -1.0]" in doc.text()          # saved with the scene
    unlit = live.render("sorted", doc.scene.camera, lit=False)
    assert unlit[0, 0, :3].max() == 0.0 and unlit[..., 3].max() > 0.0   # the noise alone


def test_hair_table_is_the_fibre_models_far_field():
    """The realtime hair phase is model/fibre.py's far field tabulated (the model written once):
    a table entry equals the model at that cell's centre; the albedo is its integral and, with
    no pigment, 1 (the model is energy-conserving)."""
    from mi_shellnoise.model import fibre
    from realtime.lighting import Lighting
    sc = S.loads(SHOT + '[material]\nalbedo = [1, 1, 1]\nphase = { type = "hair", eumelanin = 0.0,'
                 ' pheomelanin = 0.0 }\n', "hair.toml")
    L = Lighting(sc)
    n = 16
    tab, a = L.hair_table(n)
    i, j, k = 3, 11, 5
    si, so, dp = 2 * (i + 0.5) / n - 1, 2 * (j + 0.5) / n - 1, np.pi * (k + 0.5) / n
    x, y = fibre.frame(np.array([0.0, 0.0, 1.0]))
    wi = np.sqrt(1 - si * si) * x + si * np.array([0, 0, 1.0])
    wo = np.sqrt(1 - so * so) * (np.cos(dp) * x + np.sin(dp) * y) + so * np.array([0, 0, 1.0])
    ref = fibre.far_field(wi[None], wo[None], np.array([[0, 0, 1.0]]), L.hair, nodes=32)[0]
    assert np.allclose(tab[i, j, k], ref, rtol=1e-9)
    assert np.allclose(a[2:-2], 1.0, atol=0.06)        # midpoint rule on a 16^2 grid


def test_environment_occlusion_by_env_shadows():
    """An opaque slab of noise over a wall lit by a constant environment: unshadowed, the wall
    receives pi L everywhere; with env_shadows the wall behind the slab loses the directions
    the slab covers, the wall far from it keeps (nearly) all."""
    n = 21
    xy = np.stack(np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n)), -1).reshape(-1, 2)
    mean = np.concatenate([xy, np.full((len(xy), 1), -0.7)], 1)
    gs = GaussianSet(mean, np.tile(np.eye(3), (len(mean), 1, 1)), np.full((len(mean), 3), 0.1),
                     np.full(len(mean), 0.2), np.ones((len(mean), 3)))       # tau ~ 19: opaque
    text = SHOT.replace("[0.0, 0.0, 4.0]", "[0.0, 0.0, 6.0]").replace("fov_y = 30.0", "fov_y = 90.0") \
        + FLOOR.format(z=-1.0, rho=0.5) + '[environment]\ntype = "constant"\nradiance = [1, 1, 1]\n' \
        + "[material]\nalbedo = [0, 0, 0]\n"
    sc = S.loads(text, "shot.toml")
    out = {}
    for k in (0, 8):
        r = Renderer(gs, sc.camera, sc.background, shot=sc, size=128, env_shadows=k)
        out[k] = r.lighting.prepare(r, context.Timer(r.ctx))
    lit = 0.5                                      # rho / pi x pi L
    assert np.allclose(out[0], lit, rtol=1e-3)     # the SH term alone: no occlusion
    assert out[8][14:18, 14:18].mean() < 0.35 * lit
    assert out[8][0, 0].mean() > 0.8 * lit



def ball_on_floor(ks=(0, 8), R=0.5, rho=0.5):
    """A diffuse ball of radius R resting on a floor under a constant environment of radiance 1,
    seen from above: the surfaces' radiance for each env_shadows in ``ks``, the closed form
    rho (1 - F) on the floor (F = R^2 R / d^3: the form factor of the ball from a floor point at
    distance d from its centre), and the mask of floor pixels off the contact point."""
    text = f"""
[mesh]
shape = "plane"
size = [0.1, 0.1]
[shell]
cell_size = 0.5
impulses_per_cell = 1.0
[[shell.kernel]]
scales = [0.02, 0.02, 0.02]
mass = 1e-9
colour = [1.0, 1.0, 1.0]
[[object]]
name = "ball"
shape = "sphere"
scale = {R}
translate = [0.0, {R}, 0.0]
bsdf = {{ type = "diffuse", reflectance = [{rho}, {rho}, {rho}] }}
[[object]]
name = "floor"
shape = "plane"
size = [40.0, 40.0]
bsdf = {{ type = "diffuse", reflectance = [{rho}, {rho}, {rho}] }}
[environment]
type = "constant"
radiance = [1.0, 1.0, 1.0]
[camera]
origin = [0.0, 7.0, 0.0]
target = [0.0, 0.0, 0.0]
up = [0.0, 0.0, -1.0]
fov_y = 40.0
resolution = [64, 64]
"""
    sc = S.loads(text, "ball.toml")
    gs = GaussianSet([[0.0, R, 0.0]], np.eye(3)[None], [[0.02] * 3], [1e-9], [[1.0] * 3])
    cam = sc.camera
    o = np.asarray(cam.origin, float)
    d = cam.pixel_rays().reshape(cam.height, cam.width, 3)
    p = o + d * (-o[1] / d[..., 1:2])                       # the floor point of each pixel
    c = np.array([0.0, R, 0.0])
    oc = o - c                                              # rays that hit the ball first
    b = np.einsum("hwk,k->hw", d, oc)
    hits_ball = b * b - (oc @ oc - R * R) > 0.0
    dist = np.linalg.norm(p - c, axis=-1)
    want = rho * (1.0 - R ** 3 / dist ** 3)
    out = {}
    for k in ks:
        r = Renderer(gs, cam, sc.background, shot=sc, size=128, env_shadows=k)
        out[k] = r.lighting.prepare(r, context.Timer(r.ctx)).mean(-1)
        r.release()
    return out, want, ~hits_ball & (dist > 1.2 * R), dist


def test_environment_occlusion_of_a_ball_on_a_floor_against_its_closed_form():
    """With env_shadows each of the K directions stands for its cone of the sphere (soft
    shadows): the floor around a ball follows the closed form (ball_on_floor), with no hard
    streaks and no edge where a direction's shadow map ends."""
    rho, R = 0.5, 0.5
    out, want, floor, dist = ball_on_floor((0, 8), R, rho)
    assert np.allclose(out[0][floor], rho, rtol=1e-3)       # unshadowed: rho L everywhere
    err = out[8] - want
    # measured: RMSE 0.015 (point lookups per direction, hard-edged: 0.032), and beyond 2 R
    # 0.011 (0.026); right at the contact the cones' estimate is light (0.44 against 0.41)
    assert np.sqrt(np.mean(err[floor] ** 2)) < 0.02, np.sqrt(np.mean(err[floor] ** 2))
    away = floor & (dist > 2 * R)
    assert np.sqrt(np.mean(err[away] ** 2)) < 0.016, np.sqrt(np.mean(err[away] ** 2))
    near = floor & (dist < 2 * R)                           # the contact shadow is there
    assert out[8][near].mean() < 0.93 * rho


def test_environment_occlusion_is_on_by_default_where_there_is_an_environment():
    from realtime.lighting import ENV_SHADOWS
    sky = '[environment]\ntype = "constant"\nradiance = [1, 1, 1]\n'
    gs = one_gaussian()
    for text, want in ((SHOT + sky, ENV_SHADOWS), (SHOT + SUN.format(dx=0.1, dy=0.2), 0)):
        sc = S.loads(text, "shot.toml")
        r = Renderer(gs, sc.camera, sc.background, shot=sc)
        assert len(r.lighting.env_directions()[0]) == want
        r.release()
    r = Renderer(gs, sc.camera, sc.background)
    r.set_shot(S.loads(SHOT + sky, "shot.toml"), env_shadows=0)
    assert len(r.lighting.env_directions()[0]) == 0
    r.release()


@pytest.mark.parametrize("shape", ["sheet", "tilted sheet", "volume"])
def test_a_lone_gaussian_under_the_sky_is_the_path_tracers(shape):
    """One dense Gaussian (optical depth 2 face-on) under a constant sky, nothing else: its
    light is the environment's through its own attenuation, averaged over where it scatters
    (shade.comp own_factor), with the environment's occlusion maps (env_shadows 8, its own share
    of each map taken out) and without them (its own attenuation alone), as the path tracer
    single-scatters it (max_depth 2, 512 spp): within 8 %. Before, the maps' own share was kept
    for a volume and its own attenuation never applied: 64 % too bright unshadowed."""
    pytest.importorskip("mitsuba")
    from mi_shellnoise.mitsuba.reference import Reference
    sky = '[environment]\ntype = "constant"\nradiance = [1, 1, 1]\n'
    sc = S.loads(SHOT + sky + "[material]\nalbedo = [0.8, 0.8, 0.8]\n[render]\nmax_depth = 2\n",
                 "shot.toml")
    frame = {"tilted sheet": [[1, 0, 0], [0, 0.6, -0.8], [0, 0.8, 0.6]]}.get(shape, np.eye(3))
    gs = GaussianSet([[0.0, 0.0, 0.0]], np.asarray(frame, float)[None],
                     [[0.2, 0.2, 0.2 if shape == "volume" else 0.0]], [0.5], [[1.0, 1.0, 1.0]])
    want = Reference(sc, gaussians=gs).render(512, 0)[12:20, 12:20].mean()
    for k in (0, 8):
        r = Renderer(gs, sc.camera, sc.background, shot=sc, size=128, env_shadows=k,
                     multiple=False)
        got = r.render("sorted")[12:20, 12:20, :3].mean()
        r.release()
        assert abs(got / want - 1.0) < 0.08, (shape, k, got, want)
        # the dual scattering finds no neighbourhood round a lone Gaussian: next to nothing
        r = Renderer(gs, sc.camera, sc.background, shot=sc, size=128, env_shadows=k)
        ms = r.render("sorted")[12:20, 12:20, :3].mean()
        r.release()
        print(shape, k, got, ms)
        assert 1.0 <= ms / got < 1.05, (shape, k, ms, got)


def test_kernels_on_a_slanted_surface_keep_their_part_in_front():
    """Sub-pixel Gaussians one sigma in front of a wall seen at 60 degrees: each keeps the part
    in front of the wall, Phi(1) = 0.84 of its optical depth, wherever it lies in its pixel (the
    surface's plane moves with the Gaussian, common.glsl gauss_clip). Cutting every Gaussian at
    the pixel centre's surface distance keeps about half instead: a pixel spans 0.07 of depth
    on this wall, seven sigmas, so a Gaussian is wholly in front or wholly behind."""
    th = np.radians(60.0)
    n = np.array([np.sin(th), 0.0, np.cos(th)])            # the wall's normal, towards the camera
    u, v = np.array([np.cos(th), 0.0, -np.sin(th)]), np.array([0.0, 1.0, 0.0])
    wall = FLOOR.format(z=0.0, rho=0.0).replace("rotate = [90.0, 0.0, 0.0]",
                                                 "rotate = [90.0, 60.0, 0.0]")
    rng = np.random.default_rng(4)
    k, sig = 600, 0.01
    ab = rng.uniform(-0.7, 0.7, (k, 2))
    mean = ab[:, :1] * u + ab[:, 1:] * v + sig * n
    gs = GaussianSet(mean, np.tile(np.eye(3), (k, 1, 1)), np.full((k, 3), sig),
                     np.full(k, 2e-6), np.ones((k, 3)))
    sc_wall, sc_free = S.loads(SHOT + wall, "shot.toml"), S.loads(SHOT, "shot.toml")
    for method in ("sorted", "oit", "hybrid", "raymarch"):
        a = Renderer(gs, sc_wall.camera, shot=sc_wall, size=128).render(method)[..., 3]
        b = Renderer(gs, sc_free.camera).render(method)[..., 3]
        ratio = -np.log1p(-a).sum() / -np.log1p(-b).sum()
        assert abs(ratio - 0.8413) < 0.04, (method, ratio)


TRI_TWICE = "v -0.5 0 -0.5\nv 0.5 0 -0.5\nv 0 0 0.5\nf 1 3 2\nf 1 2 3\n"
FURRY = """
[mesh]
{mesh}
[shell]
cell_size = 0.1
impulses_per_cell = 2.0
height = [0.0, 0.05]
[[shell.kernel]]
scales = [0.01, 0.01, 0.02]
mass = 3e-3
colour = [1.0, 0.6, 0.3]
[camera]
origin = [0.0, 1.5, 1.5]
target = [0.0, 0.0, 0.0]
resolution = [40, 40]
"""


@pytest.mark.parametrize("mesh", ['file = "tri.obj"', 'shape = "sphere"\nradius = 0.5\n'
                                                      'subdivisions = 3'])
def test_realtime_and_reference_agree_on_a_body_without_lights(tmp_path, mesh):
    """A closed mesh and no light: both renderers draw the body unlit (black, occluding) and
    the noise emission-absorption (the reference's ``ea``); the realtime one lit the noise by
    no light (black fur) before. A triangle given twice in opposite windings is one open
    surface for both (it looked closed: a body of zero volume whose vertex normals cancel)."""
    pytest.importorskip("mitsuba")
    from mi_shellnoise.mitsuba.reference import Reference
    (tmp_path / "tri.obj").write_text(TRI_TWICE)
    (tmp_path / "s.toml").write_text(FURRY.format(mesh=mesh))
    sc = S.load(str(tmp_path / "s.toml"))
    assert sc.body is None if "tri" in mesh else sc.body is not None
    rt = Renderer(sc.noise(), sc.camera, sc.background, shot=sc).render("sorted")[..., :3]
    ref = Reference(sc, "auto").render(64, 1)
    assert np.isfinite(rt).all() and ref.mean() > 0.02
    assert abs(rt.mean() / ref.mean() - 1) < 0.1, (rt.mean(), ref.mean())
    assert np.sqrt(np.mean((rt - ref) ** 2)) < 0.2 * ref.std()


def test_vertex_normals_that_cancel_fall_back_to_a_face_normal():
    """Two faces meeting at one vertex with opposite normals: that vertex's normal is its
    first face's, not 0 (which the realtime surface shader turned into NaN)."""
    import trimesh
    from mi_shellnoise.shot import _vertex_normals
    v = [[0, 0, 0], [1, 0, 0], [0, 0, 1], [-1, 0, 0], [0, 0, -1]]
    m = trimesh.Trimesh(v, [[0, 1, 2], [0, 4, 3]], process=False)
    assert np.linalg.norm(np.asarray(m.vertex_normals)[0]) < 0.5        # they cancel
    n = _vertex_normals(m)
    assert np.allclose(np.linalg.norm(n, axis=1), 1) and np.allclose(n[0], m.face_normals[0])


@pytest.mark.slow
def test_dual_scattering_adds_the_light_of_higher_orders():
    """The packaged grass_lit shot at 32x32: over the grass, single scattering (multiple off)
    gives the path tracer's max_depth 2 image (within 8 %), and the dual scattering (shade.comp,
    the default) the light of max_depth 8 (within 10 %), each nearer its own reference than the
    other; 96x96 figures in docs/REALTIME.md."""
    pytest.importorskip("mitsuba")
    from mi_shellnoise.mitsuba.reference import Reference
    sc = S.load(os.path.join(SCENES, "grass_lit.toml")).with_camera(resolution=(32, 32))
    refs = {}
    for depth in (2, 8):
        sc.render = dict(sc.render, max_depth=depth)
        refs[depth] = Reference(sc).render(32, 5)
    got = {}
    for multiple in (False, True):
        r = Renderer(sc.noise(), sc.camera, sc.background, shot=sc, multiple=multiple)
        img = r.render("sorted")
        grass = img[..., 3] > 0.5
        got[multiple] = img[grass][:, :3].mean()
        r.release()
    want = {d: refs[d][grass].mean() for d in refs}
    assert abs(got[False] / want[2] - 1) < 0.08, (got, want)
    assert abs(got[True] / want[8] - 1) < 0.10, (got, want)
    assert abs(got[True] - want[8]) < abs(got[False] - want[8])
    assert abs(got[False] - want[2]) < abs(got[True] - want[2])
