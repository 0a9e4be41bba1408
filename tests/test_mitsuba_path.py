"""``shellnoise_path``: the noise as an object of a whole Mitsuba scene, traced with surfaces,
BSDFs and every emitter type.

Monte Carlo comparisons estimate each render's own noise from two independent renders
(per-pixel RMSE of the pair / 2 is the standard deviation of their mean) and require the
difference of two methods to stay within a stated multiple of the combined noise; means
within 1 %. Tiny images, few samples: each test runs in seconds (volpath ones: tens on a
loaded 2-core machine)."""
import os

import numpy as np
import pytest

import mi_shellnoise.mitsuba
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")
mi_shellnoise.mitsuba.register()

from mi_shellnoise import scene as S  # noqa: E402
from mi_shellnoise.camera import Camera  # noqa: E402
from mi_shellnoise.model.gaussian import GaussianSet  # noqa: E402
from mi_shellnoise.mitsuba.reference import MethodError, Reference  # noqa: E402
from mi_shellnoise.mitsuba.render import medium_box, sensor_dict  # noqa: E402

T4 = mi.ScalarTransform4f
RGB = lambda *v: {"type": "rgb", "value": list(v)}  # noqa: E731
CAM = Camera(origin=(0, 0.3, 2.5), target=(0, 0, 0), resolution=(12, 12), fov_y_deg=35)


def blobs(n=25, seed=3, flat=False, colour=None, mass=1.0):
    rng = np.random.default_rng(seed)
    sc = rng.uniform(0.06, 0.15, (n, 3))
    if flat:
        sc[:, 2] = 0.0
    col = rng.uniform(0.4, 1.0, (n, 3)) if colour is None else np.full((n, 3), colour)
    return GaussianSet(rng.uniform(-0.35, 0.35, (n, 3)), np.linalg.qr(rng.normal(size=(n, 3, 3)))[0],
                       sc, rng.uniform(0.02, 0.06, n) * mass, col)


def noise(gs, **kw):
    n = mi.load_dict({"type": "shellnoise", "albedo": mi.ScalarColor3f(0.9, 0.9, 0.9), **kw})
    n.set_gaussians(gs)
    return n


SUN = {"sun": {"type": "directional", "direction": [-0.4, -1.0, -0.3],
               "irradiance": RGB(2.0, 2.0, 2.0)}}
SKY = {"sky": {"type": "constant", "radiance": RGB(0.3, 0.35, 0.45)}}
GEOMETRY = {
    "floor": {"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": RGB(0.6, 0.5, 0.4)},
              "to_world": T4().translate([0, -0.6, 0]) @ T4().rotate([1, 0, 0], -90) @ T4().scale(3)},
    "ball": {"type": "sphere", "radius": 0.2, "center": [0.55, -0.4, 0.2],
             "bsdf": {"type": "roughplastic", "alpha": 0.2, "diffuse_reflectance": RGB(0.2, 0.4, 0.7)}},
    "metal": {"type": "sphere", "radius": 0.15, "center": [-0.5, -0.45, 0.3],
              "bsdf": {"type": "roughconductor", "alpha": 0.15}},
}
LIGHTS = {
    "lamp": {"type": "point", "position": [-1.0, 1.0, 1.0], "intensity": RGB(1.5, 1.5, 1.5)},
    "spot": {"type": "spot", "intensity": RGB(4.0, 4.0, 4.0), "cutoff_angle": 30.0,
             "to_world": T4().look_at(origin=[1, 2, 1], target=[0, 0, 0], up=[0, 1, 0])},
    "area": {"type": "rectangle", "emitter": {"type": "area", "radiance": RGB(3.0, 3.0, 3.0)},
             "to_world": T4().translate([0, 2, 0]) @ T4().rotate([1, 0, 0], 90) @ T4().scale(0.5)},
}


def scene(cam=CAM, **entries):
    return mi.load_dict({"type": "scene", "sensor": sensor_dict(cam), **entries})


def img(sc, integ, spp, seed=0):
    out = np.array(mi.render(sc, integrator=integ, spp=spp, seed=seed), np.float64)[..., :3]
    assert np.all(np.isfinite(out)) and out.min() >= 0
    return out


def pair(sc, integ, spp, seed):
    """Mean of two independent renders and the per-pixel RMS standard deviation of it."""
    a, b = img(sc, integ, spp, seed), img(sc, integ, spp, seed + 1)
    return 0.5 * (a + b), 0.5 * np.sqrt(np.mean((a - b) ** 2))


def mismatch(a, sa, b, sb, k=1.6) -> str:
    """Why two renders (means a, b with RMS noise sa, sb) disagree, or "" where they agree:
    RMSE within k x their combined noise and image means within 1 %."""
    rmse = np.sqrt(np.mean((a - b) ** 2))
    why = []
    if not rmse < k * np.hypot(sa, sb):
        why.append(f"RMSE {rmse:.4g} over {k} x noise {np.hypot(sa, sb):.4g}")
    if not abs(a.mean() / b.mean() - 1) < 0.01:
        why.append(f"means {a.mean():.5g} vs {b.mean():.5g}")
    return "; ".join(why)


def path(**kw):
    return mi.load_dict({"type": "shellnoise_path", **kw})


# --------------------------------------------------------------------------- the branches

def test_no_emitters_is_the_ea_kernel():
    from mi_shellnoise.mitsuba.path_integrator import choose_kernel
    gs = blobs()
    sc = scene(fur=noise(gs), **GEOMETRY)
    assert choose_kernel(1, False, -1.0, True, False, -1) == "ea"
    a = img(sc, path(), 4)
    ea = mi.load_dict({"type": "shellnoise_ea"})
    ea.set_gaussians(gs)
    assert np.array_equal(a, img(scene(**GEOMETRY), ea, 4))
    assert a.max() > 0.05                       # the noise is there, the surfaces are black


def test_noise_and_lights_only_is_the_lit_kernel():
    from mi_shellnoise.mitsuba.path_integrator import choose_kernel
    gs = blobs()
    assert choose_kernel(1, True, -1.0, False, False, 3) == "lit"
    a = img(scene(fur=noise(gs, phase="hg", g=0.5), **SUN), path(max_depth=3), 4)
    lit = mi.load_dict({"type": "shellnoise_lit", "albedo": mi.ScalarColor3f(0.9, 0.9, 0.9),
                        "phase": "hg", "g": 0.5, "max_depth": 3})
    lit.set_gaussians(gs)
    assert np.array_equal(a, img(scene(**SUN), lit, 4))


@pytest.mark.parametrize("flat, depth", [(False, 3), (True, 2)])
def test_general_loop_agrees_with_lit(flat, depth, monkeypatch):
    """The general loop (forced: ``choose_kernel`` patched) against the lit kernel on a
    noise-only scene: volumetric multiple scattering, and sheets in single scattering (lit's
    exact thin-slab factor against the loop's exact in-slab event depth)."""
    from mi_shellnoise.mitsuba import path_integrator as P
    gs = blobs(flat=flat, mass=2.0)
    sc = scene(fur=noise(gs), **SUN)
    monkeypatch.setattr(P, "choose_kernel", lambda *args: "path")
    a, sa = pair(sc, path(max_depth=depth), 64, 10)
    monkeypatch.undo()
    lit = mi.load_dict({"type": "shellnoise_lit", "albedo": mi.ScalarColor3f(0.9, 0.9, 0.9),
                        "max_depth": depth})
    lit.set_gaussians(gs)
    b, sb = pair(scene(**SUN), lit, 64, 20)
    assert b.mean() > 1e-3
    assert not (why := mismatch(a, sa, b, sb)), why


# --------------------------------------------------------------------------- correctness

def test_surfaces_only_equal_mitsuba_path():
    """(c) no noise: a plain path tracer; every emitter type at once, against ``path``."""
    sc = scene(**GEOMETRY, **SUN, **SKY, **LIGHTS)
    for depth in (2, 4):
        a, sa = pair(sc, path(max_depth=depth), 256, 30)
        b, sb = pair(sc, mi.load_dict({"type": "path", "max_depth": depth}), 256, 40)
        assert not (why := mismatch(a, sa, b, sb)), why


@pytest.mark.parametrize("flat", [False, True])
@pytest.mark.parametrize("phase", [{"phase": "isotropic"}, {"phase": "hg", "g": 0.6},
                                   {"phase": "fibre", "beta": 0.3},
                                   {"phase": "hair", "eumelanin": 0.0, "pheomelanin": 0.0}])
def test_white_furnace(flat, phase):
    """(b) albedo 1, white kernels, a white diffuse ball, constant environment of radiance 1:
    nothing absorbs, so every pixel is 1: Student t per pixel from 16 independent renders
    (15 degrees of freedom; the per-sample distribution is skewed, so the bound is 6), and
    the image mean within 1 % (or 4 standard errors)."""
    gs = blobs(flat=flat, colour=1.0, mass=4.0)
    n = noise(gs, albedo=mi.ScalarColor3f(1, 1, 1), **phase)
    sc = scene(CAM.__class__(origin=(0, 0, 2.5), resolution=(10, 10), fov_y_deg=30), fur=n,
               sky={"type": "constant", "radiance": RGB(1, 1, 1)},
               ball={"type": "sphere", "radius": 0.15, "center": [0.1, 0, 0],
                     "bsdf": {"type": "diffuse", "reflectance": RGB(1, 1, 1)}})
    p = path()
    ims = np.stack([img(sc, p, 8, s) for s in range(16)])
    m, se = ims.mean(0), ims.std(0, ddof=1) / 4
    t = (m - 1) / np.maximum(se, 1e-4)
    # the image mean: within 1 %, or within 4 of its standard errors (16 renders) where
    # those exceed it (with sheets the standard error is 0.4 %: 1 % alone is 2.6 of them)
    se_mean = ims.mean((1, 2, 3)).std(ddof=1) / 4
    assert abs(m.mean() - 1) < max(0.01, 4 * se_mean) and np.abs(t).max() < 6.0, \
        (m.mean(), se_mean, np.abs(t).max())
    assert ims.std() > 0.005                    # the noise scatters: not a trivial image


@pytest.mark.parametrize("lights", ["sky and sun", "lamps"])
def test_volpath_agreement(lights):
    """(a) a volumetric noise in a scene with surfaces, a sky and a sun (or point, spot and
    area lamps: a noise vertex's visibility ray must stop at the lamp, or an area lamp
    shadows itself): shellnoise_path against Mitsuba's volpath on the same noise (the
    shellnoise medium in a null box)."""
    gs = blobs(n=12, mass=1.5)
    shot = dict(GEOMETRY, **(dict(SKY, **SUN) if lights == "sky and sun" else LIGHTS))
    shot.pop("metal")
    cam = Camera(origin=(0, 0.3, 2.5), resolution=(10, 10), fov_y_deg=35)
    m = noise(gs, phase={"type": "hg", "g": 0.4})
    vp = scene(cam, box=medium_box(m, m.bbox_lo, m.bbox_hi), **shot)
    a, sa = pair(vp, mi.load_dict({"type": "volpath", "max_depth": -1}), 128, 50)
    b, sb = pair(scene(cam, fur=noise(gs, phase={"type": "hg", "g": 0.4}), **shot), path(),
                 128, 60)
    assert not (why := mismatch(a, sa, b, sb)), why


@pytest.mark.parametrize("flat", [False, True])
def test_mixed_tracking_agrees_with_closed_forms(flat):
    """The default walks (camera segments closed form, later segments analog free flights,
    shadow rays and last segments roulette transmittance below rr_transmittance) against
    closed forms on every segment and shadow ray (``tracking = closed``): the same image
    within noise, in a scene with surfaces, a sky and a sun; a bad value is refused."""
    gs = blobs(flat=flat, mass=3.0)
    sc = scene(fur=noise(gs, phase="hg", g=0.3), **GEOMETRY, **SKY, **SUN)
    # 8 independent renders each: per-pixel noise and the noise of the image mean (the
    # image mean of 2 x 96 spp still varies by ~0.5 % here, too much for a 1 % bound)
    a = np.stack([img(sc, path(max_depth=5, rr_transmittance=0.3), 32, 70 + s) for s in range(8)])
    b = np.stack([img(sc, path(max_depth=5, tracking="closed"), 32, 90 + s) for s in range(8)])
    assert b.mean() > 1e-2
    sd = lambda x: np.sqrt(np.mean(x.var(0, ddof=1)) / len(x))            # noqa: E731
    rmse = np.sqrt(np.mean((a.mean(0) - b.mean(0)) ** 2))
    assert rmse < 1.6 * np.hypot(sd(a), sd(b)), (rmse, sd(a), sd(b))
    ma, mb = a.mean((1, 2, 3)), b.mean((1, 2, 3))
    se = np.hypot(ma.std(ddof=1), mb.std(ddof=1)) / np.sqrt(8)
    assert abs(ma.mean() - mb.mean()) < 4 * se and abs(ma.mean() / mb.mean() - 1) < 0.02
    for bad in ({"tracking": "delta"}, {"rr_transmittance": 1.0}):
        with pytest.raises(Exception, match=f"shellnoise_path: {next(iter(bad))}: expected"):
            path(**bad)           # (Mitsuba wraps the plugin's ValueError)


@pytest.mark.parametrize("case", ["volumetric", "flat", "two noises", "unbounded", "closed"])
def test_deferred_shadows_equal_inline(case, monkeypatch):
    """Shadow rays and last segments walked after the path loop (``ShadowQueue``: one batch,
    persistent lanes) give the image of walking them inside it (what the loop does where the
    queue would exceed ``QUEUE_BYTES``: here 0), the same estimates pixel for pixel: sheets
    (their slab factor and skipped own sheet), two noises (each skips only its own), an
    unbounded max_depth (the first 8 depths deferred, deeper ones in the loop) and
    closed-form tracking; the same render twice is the same image."""
    from mi_shellnoise.mitsuba import shadow_queue
    gs = blobs(flat=case == "flat", mass=3.0)
    noises = {"fur": noise(gs, phase="hg", g=0.3)}
    if case == "two noises":
        noises["moss"] = noise(blobs(seed=9, flat=True, mass=2.0))
    sc = scene(**noises, **GEOMETRY, **SKY, **SUN, **LIGHTS)
    kw = {"max_depth": -1, "rr_depth": 12} if case == "unbounded" else {"max_depth": 5}
    if case == "closed":
        kw["tracking"] = "closed"
    monkeypatch.setattr(shadow_queue, "QUEUE_BYTES", 0)
    a = img(sc, path(**kw), 8, 21)
    monkeypatch.undo()
    b = img(sc, path(**kw), 8, 21)
    assert a.mean() > 1e-2
    assert np.allclose(a, b, rtol=1e-5, atol=1e-6), np.abs(a - b).max()
    assert np.array_equal(b, img(sc, path(**kw), 8, 21))      # repeatable to the last bit


def test_packet_order_is_a_permutation_that_keeps_the_image(monkeypatch):
    """The paths run in Morton pixel order (``ShellNoisePath._packet_order``: a pixel's
    samples together, 16 paths of a packet a 2D block of pixels); the image is the one of
    Mitsuba's row order to the last bit, since a path's numbers depend on its key alone."""
    from mi_shellnoise.mitsuba import path_integrator as P
    sc = scene(fur=noise(blobs(mass=3.0), phase="hg", g=0.3), **GEOMETRY, **SKY, **SUN)
    spp = 2
    w, h = (int(v) for v in sc.sensors()[0].film().crop_size())
    order = np.array(P.ShellNoisePath._packet_order(sc, w * h * spp))
    assert np.array_equal(np.sort(order), np.arange(w * h * spp))
    pix = order // spp
    assert np.array_equal(pix[0::2], pix[1::2])              # a pixel's samples together
    x, y = pix % w, pix // w
    blk = slice(0, 16)                                       # the first packet: a 4x2 block
    assert np.ptp(x[blk]) == 3 and np.ptp(y[blk]) == 1
    assert P.ShellNoisePath._packet_order(sc, w * h * spp + 1) is None
    a = img(sc, path(max_depth=4), spp, 5)
    monkeypatch.setattr(P.ShellNoisePath, "_packet_order", classmethod(lambda cls, sc, n: None))
    b = img(sc, path(max_depth=4), spp, 5)
    assert a.mean() > 1e-2 and np.array_equal(a, b)


@pytest.mark.parametrize("integrator", ["shellnoise_path", "shellnoise_lit", "shellnoise_ea"])
def test_a_new_seed_reuses_the_compiled_kernels(integrator):
    """A progressive render's passes differ only in their seed: no kernel of the renderer may
    be compiled again for a new seed (a count that varies with it, such as the number of
    deferred shadow rays, must not enter a kernel as a literal: it did, 0.08 s per pass)."""
    import drjit as dr
    gs = blobs()
    entries = {"fur": noise(gs, phase="hg", g=0.3), **SUN}
    if integrator == "shellnoise_path":
        entries.update(GEOMETRY, **SKY)
    sc = scene(**entries)
    integ = mi.load_dict({"type": integrator, **({} if integrator == "shellnoise_ea" else
                                                 {"max_depth": 3})})
    if integrator != "shellnoise_path":
        integ.set_gaussians(gs)
    img(sc, integ, 4, 1)
    dr.kernel_history_clear() if hasattr(dr, "kernel_history_clear") else None
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        dr.kernel_history()                    # (drop what came before)
        img(sc, integ, 4, 2)
        hist = dr.kernel_history()
    big = [h for h in hist if h.get("operation_count", 0) > 500]
    assert big, [h.get("operation_count") for h in hist]
    assert all(h["cache_hit"] for h in big), [(h["operation_count"], h["cache_hit"]) for h in big]


def test_one_colour_skips_the_event_colour_exactly():
    """Where every Gaussian has the same colour the tracers skip the Rao-Blackwellized colour
    of an event (it is that colour): the same image as computing it; two colours keep it."""
    gs = blobs(colour=0.7)
    sc = scene(fur=(n := noise(gs, phase="hg", g=0.3)), **GEOMETRY, **SKY, **SUN)
    assert n.tracer.rec.one_colour and not noise(blobs()).tracer.rec.one_colour
    a = img(sc, path(max_depth=4), 8, 5)
    n.tracer.rec.one_colour = False
    b = img(sc, path(max_depth=4), 8, 5)
    assert a.mean() > 1e-2 and np.allclose(a, b, rtol=1e-5, atol=1e-6), np.abs(a - b).max()


# --------------------------------------------------------------------------- scene object

def test_lookdev_parameters_edit_without_rebuild():
    gs = blobs()
    n = noise(gs, phase="hg", g=0.3)
    sc = scene(fur=n, **SUN, **SKY, **GEOMETRY)
    params = mi.traverse(sc)
    for k in ("fur.density_scale", "fur.albedo", "fur.tint", "fur.g"):
        assert k in params, list(params.keys())
    p = path(max_depth=3)
    base = img(sc, p, 8)
    grid = n.tracer.grid
    params["fur.density_scale"] = 0.0
    params.update()
    empty = img(sc, p, 8)
    assert n.tracer.grid is grid                # nothing rebuilt
    assert np.allclose(empty, img(scene(**SUN, **SKY, **GEOMETRY), p, 8), atol=1e-5)
    params["fur.density_scale"] = 1.0
    params["fur.albedo"] = mi.Color3f(0.2, 0.2, 0.2)
    params.update()
    dark = img(sc, p, 8)
    params["fur.albedo"] = mi.Color3f(0.9, 0.9, 0.9)
    params.update()
    assert np.array_equal(img(sc, p, 8), base) and dark.mean() < base.mean()


def test_to_world_places_the_noise():
    gs = blobs()
    M = T4().translate([0.3, -0.2, 0.1]) @ T4().rotate([0, 1, 0], 30) @ T4().scale(0.8)
    n = noise(gs, to_world=M)
    moved = gs.transformed(np.array(M.matrix, np.float64))
    assert np.allclose(moved.mass, gs.mass * 0.8 ** 3)
    assert np.allclose(moved.covariance(), (0.8 ** 2) * np.einsum(
        "ij,njk,lk->nil", np.array(M.matrix)[:3, :3] / 0.8, gs.covariance(),
        np.array(M.matrix)[:3, :3] / 0.8))
    ea = mi.load_dict({"type": "shellnoise_ea"})
    ea.set_gaussians(moved)
    assert np.array_equal(img(scene(fur=n), path(), 4), img(scene(), ea, 4))


USER_SCENE = """
[mesh]
file = "ball.obj"
[shell]
cell_size = 0.17
impulses_per_cell = 3.0
seed = 2
height = [0.0, 0.0]
[[shell.kernel]]
offset = [0.0, 0.0, 0.04]
scales = [0.015, 0.015, 0.04]
mass = 2.0e-4
colour = [0.8, 0.6, 0.4]
[fields]
bend = 20.0
[body]
bsdf = { type = "diffuse", reflectance = [0.4, 0.25, 0.15] }
[[object]]
name = "floor"
shape = "plane"
size = [6.0, 6.0]
translate = [0.0, -0.5, 0.0]
bsdf = { reflectance = [0.5, 0.5, 0.45] }
[environment]
radiance = [0.3, 0.35, 0.45]
[[light]]
type = "directional"
direction = [-0.4, -1.0, -0.3]
irradiance = [2.0, 2.0, 2.0]
[material]
albedo = [0.9, 0.9, 0.9]
phase = { type = "hg", g = 0.3 }
[camera]
origin = [0.3, 0.6, 2.4]
target = [0.0, -0.1, 0.0]
fov_y = 40.0
resolution = [16, 16]
[render]
max_depth = 5
"""


def test_user_scene_equals_scene_file_render(tmp_path):
    """The same shot, once from a scene file (``Reference``) and once written by a user as
    their own ``mi.load_dict`` scene with the noise as a ``shellnoise`` object: equal within
    noise."""
    import trimesh
    trimesh.creation.icosphere(3, 0.45).export(tmp_path / "ball.obj")
    (tmp_path / "ball.toml").write_text(USER_SCENE)
    sc = S.load(str(tmp_path / "ball.toml"))
    r = Reference(sc, "auto")
    assert r.method == "path" and r.kernel == "path"
    a = [r.render(48, s) for s in (70, 71)]
    cam = sc.camera
    user = mi.load_dict({
        "type": "scene", "sensor": sensor_dict(cam),
        "integrator": {"type": "shellnoise_path", "max_depth": 5},
        "fur": {"type": "shellnoise", "filename": str(tmp_path / "ball.toml")},
        "body": {"type": "obj", "filename": str(tmp_path / "ball.obj"),
                 "bsdf": {"type": "diffuse", "reflectance": RGB(0.4, 0.25, 0.15)}},
        "floor": {"type": "rectangle", "bsdf": {"type": "diffuse",
                                                 "reflectance": RGB(0.5, 0.5, 0.45)},
                  "to_world": T4().translate([0, -0.5, 0]) @ T4().rotate([1, 0, 0], -90)
                  @ T4().scale(3)},
        "sky": {"type": "constant", "radiance": RGB(0.3, 0.35, 0.45)},
        "sun": {"type": "directional", "direction": [-0.4, -1.0, -0.3],
                "irradiance": RGB(2.0, 2.0, 2.0)}})
    b = [np.array(mi.render(user, spp=48, seed=s), np.float64)[..., :3] for s in (80, 81)]
    sa = 0.5 * np.sqrt(np.mean((a[0] - a[1]) ** 2))
    sb = 0.5 * np.sqrt(np.mean((b[0] - b[1]) ** 2))
    why = mismatch(0.5 * (a[0] + a[1]), sa, 0.5 * (b[0] + b[1]), sb, k=1.8)
    assert not why, why


def test_methods_refuse_what_they_cannot_honour(tmp_path):
    (tmp_path / "ball.toml").write_text(USER_SCENE.replace('file = "ball.obj"',
                                                           'shape = "sphere"\nradius = 0.45'))
    sc = S.load(str(tmp_path / "ball.toml"))
    for method, match in (("ea", "ignores the scene's environment"),
                          ("lit", "cannot render its environment"),
                          ("volprim", "draws the kernels only")):
        with pytest.raises(MethodError, match=match):
            Reference(sc, method)
    dark = S.loads(USER_SCENE.replace('file = "ball.obj"', 'shape = "sphere"').split(
        "[environment]")[0], "dark.toml")
    with pytest.raises(MethodError, match="lit: the scene has no"):
        Reference(dark, "lit")
    assert Reference(dark, "auto").method == "ea"
    assert Reference(sc, "ea", noise_only=True).method == "ea"


@pytest.mark.slow
def test_production_showcase_cli_and_user_scene(tmp_path):
    """The showcase from the command line at 48x48, 4 spp: finite, floor and bunny lit; and
    the same shot as a user's own mi.load_dict scene (the noise as a shellnoise object, the
    body from the bunny asset, a floor, sky and sun) equal within noise."""
    import subprocess
    import sys
    from mi_shellnoise import imageio
    scene_path = S.example_scene("fur_bunny_lit")
    out = tmp_path / "lit.exr"
    r = subprocess.run([sys.executable, "-m", "mi_shellnoise", "reference", scene_path, "-o",
                        str(out), "--spp", "4", "--resolution", "48", "48", "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "method path" in r.stdout + r.stderr
    a, _ = imageio.read_exr(str(out))
    assert np.all(np.isfinite(a))
    assert a[44:, :, :3].mean() > 0.1                # the floor in front of the bunny
    assert a[20:30, 18:30, :3].mean() > 0.05         # the bunny's flank
    sc = S.load(scene_path).with_camera(resolution=(48, 48))
    ref = Reference(sc)
    a = [ref.render(16, s) for s in (1, 2)]
    bunny = tmp_path / "bunny.obj"
    import trimesh
    m = sc.body.mesh()
    trimesh.Trimesh(m[0], m[1], vertex_normals=m[2], process=False).export(bunny)
    floor = sc.objects[0]
    user = mi.load_dict({
        "type": "scene", "sensor": sensor_dict(sc.camera),
        "integrator": {"type": "shellnoise_path", "max_depth": 4},
        "fur": {"type": "shellnoise", "filename": scene_path},
        "body": {"type": "obj", "filename": str(bunny), "bsdf": sc.body.bsdf.mitsuba_dict()},
        "floor": {"type": "rectangle", "bsdf": floor.bsdf.mitsuba_dict(),
                  "to_world": T4().translate([0, -0.004, 0]) @ T4().rotate([1, 0, 0], -90)
                  @ T4().scale(30)},
        "sky": {"type": "constant", "radiance": RGB(*sc.environment.radiance)},
        "sun": {"type": "directional", "direction": list(sc.lights[0].direction),
                "irradiance": RGB(*sc.lights[0].irradiance)}})
    b = [np.array(mi.render(user, spp=16, seed=s), np.float64)[..., :3] for s in (3, 4)]
    sa = 0.5 * np.sqrt(np.mean((a[0] - a[1]) ** 2))
    sb = 0.5 * np.sqrt(np.mean((b[0] - b[1]) ** 2))
    why = mismatch(0.5 * (a[0] + a[1]), sa, 0.5 * (b[0] + b[1]), sb, k=1.8)
    assert not why, why
