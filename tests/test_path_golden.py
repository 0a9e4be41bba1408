"""Production renders pinned to the last bit: small shots of every branch of the Mitsuba
integrators (``shellnoise_path``'s ``ea``, ``lit`` and general-loop kernels and its options,
``shellnoise_lit`` and ``shellnoise_ea`` themselves, the packaged lit scenes) against golden
images rendered by the code before the path tracer was split into stages
(``tests/data/path_golden.npz``, written by ``python3 tests/test_path_golden.py --write``
at commit 7ff632f, when two shots set the options ``kernel = "path"`` and ``defer_shadows =
false`` that ``patches`` now stands for; rewritten once since, when the look-dev values
became device arrays (albedo and background no longer literals of the kernels: 16 of the 22
shots moved by rounding, at most 1.1e-5 relative, the rest stayed bit for bit)).

A refactoring that keeps every number keeps every bit: the images must be equal, not close.
Bits can differ where the platform differs (another Mitsuba or Dr.Jit, another CPU vector
width); the golden file records the platform it was written on, and elsewhere the images are
compared to 1e-4 relative (a change of the estimator, of a random stream or of a weight moves
pixels by far more than rounding)."""
from __future__ import annotations

import contextlib
import json
import os
import sys
from unittest import mock

import numpy as np
import pytest

import mi_shellnoise.mitsuba
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")
mi_shellnoise.mitsuba.register()

from mi_shellnoise.camera import Camera  # noqa: E402
from mi_shellnoise.model.gaussian import GaussianSet  # noqa: E402
from mi_shellnoise.mitsuba.render import sensor_dict  # noqa: E402

GOLDEN = os.path.join(os.path.dirname(__file__), "data", "path_golden.npz")
T4 = mi.ScalarTransform4f
RGB = lambda *v: {"type": "rgb", "value": list(v)}  # noqa: E731
CAM = Camera(origin=(0, 0.3, 2.5), target=(0, 0, 0), resolution=(16, 16), fov_y_deg=35)
SPP = 2         # two samples a pixel: the film's sum of them does not depend on their order


def blobs(n=25, seed=3, flat=False, mass=3.0):
    rng = np.random.default_rng(seed)
    sc = rng.uniform(0.06, 0.15, (n, 3))
    if flat:
        sc[:, 2] = 0.0
    col = rng.uniform(0.4, 1.0, (n, 3))
    return GaussianSet(rng.uniform(-0.35, 0.35, (n, 3)),
                       np.linalg.qr(rng.normal(size=(n, 3, 3)))[0], sc,
                       rng.uniform(0.02, 0.06, n) * mass, col)


def noise(gs, **kw):
    n = mi.load_dict({"type": "shellnoise", "albedo": mi.ScalarColor3f(0.9, 0.9, 0.9), **kw})
    n.set_gaussians(gs)
    return n


SUN = {"sun": {"type": "directional", "direction": [-0.4, -1.0, -0.3],
               "irradiance": RGB(2.0, 2.0, 2.0)}}
SKY = {"sky": {"type": "constant", "radiance": RGB(0.3, 0.35, 0.45)}}
GEOMETRY = {
    "floor": {"type": "rectangle", "bsdf": {"type": "diffuse",
                                            "reflectance": RGB(0.6, 0.5, 0.4)},
              "to_world": T4().translate([0, -0.6, 0]) @ T4().rotate([1, 0, 0], -90)
              @ T4().scale(3)},
    "ball": {"type": "sphere", "radius": 0.2, "center": [0.55, -0.4, 0.2],
             "bsdf": {"type": "roughplastic", "alpha": 0.2,
                      "diffuse_reflectance": RGB(0.2, 0.4, 0.7)}},
    "glass": {"type": "sphere", "radius": 0.12, "center": [-0.1, -0.45, 0.5],
              "bsdf": {"type": "dielectric"}},
    "metal": {"type": "sphere", "radius": 0.15, "center": [-0.5, -0.45, 0.3],
              "bsdf": {"type": "roughconductor", "alpha": 0.15}},
}
LAMPS = {
    "lamp": {"type": "point", "position": [-1.0, 1.0, 1.0], "intensity": RGB(1.5, 1.5, 1.5)},
    "spot": {"type": "spot", "intensity": RGB(4.0, 4.0, 4.0), "cutoff_angle": 30.0,
             "to_world": T4().look_at(origin=[1, 2, 1], target=[0, 0, 0], up=[0, 1, 0])},
    "area": {"type": "rectangle", "emitter": {"type": "area", "radiance": RGB(3.0, 3.0, 3.0)},
             "to_world": T4().translate([0, 2, 0]) @ T4().rotate([1, 0, 0], 90)
             @ T4().scale(0.5)},
}
HG = {"phase": "hg", "g": 0.3}


def scene(**entries):
    return mi.load_dict({"type": "scene", "sensor": sensor_dict(CAM), **entries})


def direct(kind, gs, **props):
    """``shellnoise_ea`` / ``shellnoise_lit`` given the Gaussians themselves."""
    integ = mi.load_dict({"type": kind, **props})
    integ.set_gaussians(gs)
    return integ


# name -> (scene entries, integrator): built when the shot is rendered
SHOTS = {
    "path ea branch": lambda: (dict(fur=noise(blobs()), **GEOMETRY), {}),
    "path lit branch": lambda: (dict(fur=noise(blobs(), **HG), **SUN), {"max_depth": 4}),
    "path lit scene, general loop": lambda: (dict(fur=noise(blobs(), **HG), **SUN),
                                             {"max_depth": 4}),
    "path volumetric": lambda: (dict(fur=noise(blobs(), **HG), **GEOMETRY, **SKY, **SUN,
                                     **LAMPS), {"max_depth": 5}),
    "path sheets": lambda: (dict(fur=noise(blobs(flat=True), **HG), **GEOMETRY, **SKY,
                                 **SUN, **LAMPS), {"max_depth": 5}),
    "path two noises": lambda: (dict(fur=noise(blobs(), **HG),
                                     moss=noise(blobs(seed=9, flat=True, mass=2.0)),
                                     **GEOMETRY, **SKY, **SUN, **LAMPS), {"max_depth": 5}),
    "path two noises, no emitters": lambda: (
        dict(fur=noise(blobs()), moss=noise(blobs(seed=9, flat=True, mass=2.0)), **GEOMETRY),
        {"background": mi.ScalarColor3f(0.2, 0.3, 0.4)}),
    "path unbounded": lambda: (dict(fur=noise(blobs(), **HG), **GEOMETRY, **SKY, **SUN),
                               {"max_depth": -1, "rr_depth": 3}),
    "path tracking closed": lambda: (dict(fur=noise(blobs(flat=True), **HG), **GEOMETRY,
                                          **SKY, **SUN, **LAMPS),
                                     {"max_depth": 5, "tracking": "closed"}),
    "path shadows inline": lambda: (dict(fur=noise(blobs(), **HG),
                                         moss=noise(blobs(seed=9, flat=True, mass=2.0)),
                                         **GEOMETRY, **SKY, **SUN),
                                    {"max_depth": 5}),
    "path no roulette of T": lambda: (dict(fur=noise(blobs(), **HG), **GEOMETRY, **SKY, **SUN),
                                      {"max_depth": 4, "rr_transmittance": 0.0}),
    "path hair": lambda: (dict(fur=noise(blobs(), phase="hair", eumelanin=0.6,
                                         pheomelanin=0.5), **GEOMETRY, **SKY, **SUN),
                          {"max_depth": 4}),
    "path fibre sheets": lambda: (dict(fur=noise(blobs(flat=True), phase="fibre", beta=0.3),
                                       **GEOMETRY, **SUN), {"max_depth": 4}),
    "path environment, no shapes": lambda: (dict(fur=noise(blobs(), **HG), **SKY, **SUN),
                                            {"max_depth": 4}),
    "path surfaces only": lambda: (dict(**GEOMETRY, **SKY, **SUN, **LAMPS), {"max_depth": 4}),
}
DIRECT = {
    "lit bounces": lambda gs: direct("shellnoise_lit", gs, albedo=mi.ScalarColor3f(0.9, 0.9, 0.9),
                                     max_depth=4, **HG),
    "lit sheets hair": lambda gs: direct("shellnoise_lit", blobs(flat=True),
                                         albedo=mi.ScalarColor3f(0.9, 0.9, 0.9), max_depth=3,
                                         phase="hair"),
    "ea two events": lambda gs: direct("shellnoise_ea", gs, events=2),
}
SCENES = {"grass_lit": (24, False), "rings": (24, False), "fur_bunny_lit": (32, True)}


def patches(name):
    """(module, attribute, value) that reach a shot's code path: the general loop on a scene
    the lit kernel would take, every shadow walk inside the loop (no queue fits 0 bytes)."""
    from mi_shellnoise.mitsuba import path_integrator, shadow_queue
    return {"path lit scene, general loop": [(path_integrator, "choose_kernel",
                                              lambda *args: "path")],
            "path shadows inline": [(shadow_queue, "QUEUE_BYTES", 0)]}.get(name, [])


def render_shot(name) -> np.ndarray:
    if name in SHOTS:
        entries, props = SHOTS[name]()
        integ = mi.load_dict({"type": "shellnoise_path", **props})
        sc = scene(**entries)
        with contextlib.ExitStack() as stack:
            for obj, attr, value in patches(name):
                stack.enter_context(mock.patch.object(obj, attr, value))
            return np.array(mi.render(sc, integrator=integ, spp=SPP, seed=7),
                            np.float32)[..., :3]
    elif name in DIRECT:
        integ = DIRECT[name](blobs())
        sc = scene(**SUN)
    else:
        from mi_shellnoise.mitsuba.reference import Reference
        from mi_shellnoise.scene import example_scene, load
        res = SCENES[name][0]
        # the noise expanded up front: these pin the integrators' kernels (render-time
        # generation draws other lattices: tests/test_render_time_generation.py)
        r = Reference(load(example_scene(name)).with_camera(resolution=(res, res)), "auto",
                      generation="upfront")
        return np.asarray(r.render(SPP, 7), np.float32)
    return np.array(mi.render(sc, integrator=integ, spp=SPP, seed=7), np.float32)[..., :3]


def platform() -> dict:
    import drjit as dr
    try:
        with open("/proc/cpuinfo") as f:
            flags = f.read()
    except OSError:
        flags = ""
    return {"mitsuba": mi.__version__, "drjit": dr.__version__,
            "avx512": "avx512f" in flags, "variant": mi.variant()}


ALL = list(SHOTS) + list(DIRECT) + list(SCENES)


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow)
                                  if n in SCENES and SCENES[n][1] else n for n in ALL])
def test_render_equals_the_golden_image(golden, name):
    """The shot renders to the golden image bit for bit (on the golden's platform), and it
    is a picture: finite, not black."""
    meta = json.loads(str(golden["meta"]))
    out = render_shot(name)
    ref = golden[name]
    assert out.shape == ref.shape and np.all(np.isfinite(out)) and ref.max() > 1e-2
    if meta["platform"] == platform():
        diff = np.argwhere(out != ref)
        assert diff.size == 0, (f"{len(diff)} values differ, first at {diff[0].tolist()}: "
                                f"{out[tuple(diff[0])]!r} vs {ref[tuple(diff[0])]!r}")
    else:
        assert np.allclose(out, ref, rtol=1e-4, atol=1e-6), np.abs(out - ref).max()


def test_golden_file_covers_every_shot(golden):
    """Each shot of this module has its golden image, and nothing else is stored."""
    assert set(golden) == set(ALL) | {"meta"}


def write(path=GOLDEN):
    """Render every shot with the code on the path and store the images (+ platform)."""
    import subprocess
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True, cwd=os.path.dirname(mi_shellnoise.__file__)).stdout.strip()
    out = {"meta": np.array(json.dumps({"platform": platform(), "commit": commit,
                                        "spp": SPP}))}
    for name in ALL:
        out[name] = render_shot(name)
        print(f"{name}: mean {out[name].mean():.5g}", flush=True)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, **out)
    os.replace(tmp, path)


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python3 tests/test_path_golden.py --write")
    write()
