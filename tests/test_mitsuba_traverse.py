"""Look-dev and differentiation through ``mi.traverse``: every traversed parameter of the
``shellnoise`` object and of the integrators updates without recompiling (Dr.Jit's kernel
history: no kernel compiled after the edit, and the image changed); each is differentiable
(reverse-mode gradient against central finite differences, within 5 %) or refuses gradient
tracking in one line; a backward pass prints no "forcing ... symbolic mode" line.

Tiny scenes (the six explicit impulses, 12x12 to 16x16): seconds each, mostly compilation."""
import numpy as np
import pytest

import mi_shellnoise.mitsuba
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")
mi_shellnoise.mitsuba.register()

import drjit as dr  # noqa: E402

from mi_shellnoise.camera import Camera  # noqa: E402
from mi_shellnoise.mitsuba.params import (GRADIENT_DRJIT, NotDifferentiableError,  # noqa: E402
                                          drjit_version)
from mi_shellnoise.mitsuba.render import sensor_dict  # noqa: E402
from mi_shellnoise.scene import example_scene  # noqa: E402

RGB = lambda *v: {"type": "rgb", "value": list(v)}  # noqa: E731
SUN = {"type": "directional", "direction": [0, -1, -0.3], "irradiance": RGB(2.0, 2.0, 2.0)}
SKY = {"type": "constant", "radiance": RGB(0.3, 0.3, 0.3)}
FD_REL = 0.05          # measured: 0.02 % (background) to 2.1 % (albedo, environment)


def scene(kernel, phase=None, side=12):
    """``kernel``: lit (sun, no surfaces: the shellnoise_lit kernel), path (+ sky: the
    general loop) or ea (no emitters: emission-absorption)."""
    cam = Camera(origin=(0, 0.2, 2.5), target=(0, 0, 0), resolution=(side, side), fov_y_deg=35)
    fur = {"type": "shellnoise", "filename": example_scene("explicit"),
           "albedo": [0.8, 0.8, 0.8], **(phase or {})}
    d = {"type": "scene", "sensor": sensor_dict(cam), "fur": fur,
         "integrator": {"type": "shellnoise_path", "max_depth": 3,
                        "background": [0.1, 0.1, 0.1]}}
    if kernel in ("lit", "path"):
        d["sun"] = SUN
    if kernel == "path":
        d["sky"] = SKY
    return mi.load_dict(d)


def render(sc, params=None, spp=4, seed=0):
    return mi.render(sc, params, spp=spp, seed=seed, seed_grad=seed + 7)


def compiled_during(fn):
    """(result of fn(), kernels compiled while it ran: launches that missed the cache)."""
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()                       # clears it
        out = fn()
        dr.eval(out)
        hist = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    return out, sum(1 for k in hist if k["type"] == dr.KernelType.JIT and not k["cache_hit"])


def edited(value):
    """Another valid value of a parameter (in range for g, beta and the hair's)."""
    v = np.array(value, np.float64).ravel()
    new = v * 0.7 + 0.05
    return type(value)(*[float(x) for x in new])


PARAMS = [("lit", None, "fur.albedo"), ("lit", None, "fur.tint"),
          ("lit", None, "fur.density_scale"), ("ea", None, "fur.tint"),
          ("ea", None, "integrator.background"), ("path", None, "fur.albedo"),
          ("path", None, "integrator.background"), ("path", {"phase": "hg", "g": 0.3}, "fur.g"),
          ("lit", {"phase": "fibre", "beta": 0.3}, "fur.beta"),
          ("lit", {"phase": "hair"}, "fur.eumelanin"),
          ("lit", {"phase": "hair"}, "fur.longitudinal_roughness")]


@pytest.mark.parametrize("kernel, phase, key", PARAMS, ids=lambda v: str(v))
def test_update_recompiles_nothing(kernel, phase, key):
    sc = scene(kernel, phase)
    p = mi.traverse(sc)
    assert key in p, list(p.keys())
    before = np.array(render(sc))
    p[key] = edited(p[key])
    p.update()
    after, compiled = compiled_during(lambda: render(sc))
    assert compiled == 0, f"{key}: {compiled} kernels compiled after the update"
    assert not np.allclose(np.array(after), before), f"{key}: the edit changed nothing"
    assert np.all(np.isfinite(np.array(after)))


def gradient(sc, key, spp=64):
    """(reverse-mode derivative of the mean pixel along the parameter's own direction,
    central finite difference of it, h = 5 %, the same samples on both sides)."""
    p = mi.traverse(sc)
    T, v0 = type(p[key]), np.array(p[key], np.float64).ravel()
    p[key] = T(*[float(x) for x in v0])
    dr.enable_grad(p[key])
    p.update()
    dr.backward(dr.mean(render(sc, p, spp, seed=1), axis=None))
    ad = float(np.sum(np.array(dr.grad(p[key]), np.float64).ravel() * v0))
    dr.disable_grad(p[key])
    h, vals = 0.05, []
    for s in (1, -1):
        p[key] = T(*[float(x) for x in v0 * (1 + s * h)])
        p.update()
        vals.append(float(np.array(render(sc, spp=spp, seed=1), np.float64).mean()))
    return ad, (vals[0] - vals[1]) / (2 * h)


@pytest.mark.parametrize("kernel, key", [("lit", "fur.albedo"), ("path", "fur.albedo"),
                                         ("lit", "fur.tint"), ("ea", "fur.tint"),
                                         ("path", "integrator.background")])
def test_gradient_matches_finite_differences(kernel, key, capfd):
    sc = scene(kernel, side=16)
    if drjit_version() < GRADIENT_DRJIT:     # Dr.Jit 1.4 (Mitsuba 3.9.0): a clear refusal
        p = mi.traverse(sc)
        dr.enable_grad(p[key])
        with pytest.raises(NotDifferentiableError, match="need Dr.Jit >= 1.5"):
            p.update()
        return
    capfd.readouterr()
    ad, fd = gradient(sc, key)
    out = capfd.readouterr()
    assert abs(fd) > 1e-5 and abs(ad - fd) <= FD_REL * abs(fd), (ad, fd)
    assert "forcing" not in out.out + out.err        # no line per nested branch
    assert mi.traverse(sc).flags(key) & mi.ParamFlags.NonDifferentiable == 0


@pytest.mark.parametrize("phase, key", [(None, "fur.density_scale"),
                                        ({"phase": "hg", "g": 0.3}, "fur.g"),
                                        ({"phase": "fibre", "beta": 0.3}, "fur.beta"),
                                        ({"phase": "hair"}, "fur.eumelanin")])
def test_non_differentiable_parameters_refuse_in_one_line(phase, key):
    sc = scene("lit", phase)
    p = mi.traverse(sc)
    assert p.flags(key) & mi.ParamFlags.NonDifferentiable
    dr.enable_grad(p[key])
    with pytest.raises(NotDifferentiableError) as e:
        p.update()
    msg = str(e.value)
    assert "\n" not in msg and repr(key.split(".")[-1]) in msg and "not differentiable" in msg


@pytest.mark.parametrize("phase, key, bad", [({"phase": "hg", "g": 0.3}, "fur.g", 1.0),
                                             ({"phase": "fibre", "beta": 0.3}, "fur.beta", 0.0)])
def test_out_of_range_phase_parameter_is_refused(phase, key, bad):
    sc = scene("lit", phase)
    p = mi.traverse(sc)
    p[key] = mi.Float(bad)
    with pytest.raises(ValueError, match=key.split(".")[-1]):
        p.update()


def test_hg_edited_to_zero_stays_finite():
    """g edited to 0 (the kind stays hg): sampling is isotropic there, no 0 / 0."""
    sc = scene("path", {"phase": "hg", "g": 0.3})
    p = mi.traverse(sc)
    p["fur.g"] = mi.Float(0.0)
    p.update()
    img = np.array(render(sc, spp=8))
    assert np.all(np.isfinite(img)) and img.max() > 0


@pytest.mark.parametrize("integrator", ["shellnoise_ea", "shellnoise_lit"])
def test_standalone_integrators_traverse_their_background(integrator):
    cam = Camera(origin=(0, 0.2, 2.5), target=(0, 0, 0), resolution=(8, 8), fov_y_deg=35)
    sc = mi.load_dict({"type": "scene", "sensor": sensor_dict(cam),
                       "integrator": {"type": integrator, "filename": example_scene("explicit"),
                                      "background": [0.1, 0.1, 0.1]}})
    p = mi.traverse(sc)
    before = np.array(render(sc))
    p["integrator.background"] = mi.Color3f(0.3, 0.2, 0.1)
    p.update()
    after, compiled = compiled_during(lambda: render(sc))
    assert compiled == 0 and np.array(after).mean() > before.mean()
