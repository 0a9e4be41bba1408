"""raymarch against the exact reference: no halo, no extra coverage, the error of sorted.

Against a Mitsuba ``shellnoise_ea`` reference (box pixel filter) and its alpha (the same
Gaussians black over a white backdrop: 1 - mean transmittance over each pixel's box), at equal
pixel rays (``supersample`` 1 and 2):

* halo: the fraction of the image where the reference has no content (alpha < 0.01) and the
  method shows some (alpha > 0.05): under 1 % (the ray marcher before the exact bins and the
  pixel footprint: 3.5 % on the fur bunny at 64x64, 0.3 % on the grass);
* extra coverage: sum over pixels of max(0, alpha - alpha_ref), as a fraction of the image:
  within 1.2 x sorted's + 0.2 % (before: 10.8 % against sorted's 1.9 % on the fur bunny, 5.5 %
  against 0.6 % on the grass);
* relative RMSE (rms(image - reference) / rms(reference)): within 1.5 x sorted's (before: 26 %
  against 9.9 %, 13 % against 2.9 %, and worse when supersampled on the grass's grazing view).
"""
import dataclasses

import numpy as np
import pytest

pytest.importorskip("moderngl")
pytest.importorskip("mitsuba")

from mi_shellnoise import scene as scene_mod  # noqa: E402
from mi_shellnoise.model.gaussian import GaussianSet  # noqa: E402
from realtime.renderer import Renderer  # noqa: E402


def reference(sc, spp):
    """(rgb, alpha) of the noise alone by shellnoise_ea at the scene's camera."""
    from mi_shellnoise.mitsuba.reference import Reference
    gs = sc.noise().gaussians()
    rgb = Reference(sc, "ea", noise_only=True, gaussians=gs).render(spp, 1)
    black = GaussianSet(gs.mean, gs.frame, gs.scale, gs.mass, np.zeros_like(gs.colour),
                        gs.truncation, gs.impulse)
    white = dataclasses.replace(sc, background=(1.0, 1.0, 1.0))
    T = Reference(white, "ea", noise_only=True, gaussians=black).render(spp, 2)
    return rgb, 1.0 - T.mean(-1)


def scores(img, rgb, alpha):
    a = img[..., 3]
    return {"halo": float(((alpha < 0.01) & (a > 0.05)).mean()),
            "extra": float(np.maximum(a - alpha, 0.0).mean()),
            "rel_rmse": float(np.sqrt(((img[..., :3] - rgb) ** 2).mean() / (rgb ** 2).mean()))}


def check(name, view, res, spp):
    from validation.cases import view_camera
    sc = scene_mod.load(scene_mod.example_scene(name))
    sc = sc.with_camera(resolution=(res, res))
    sc.camera = view_camera(sc.camera, view, (res, res))
    rgb, alpha = reference(sc, spp)
    r = Renderer(sc.noise(), sc.camera, sc.background)
    for ss in (1, 2):
        s = scores(r.render("sorted", supersample=ss), rgb, alpha)
        m = scores(r.render("raymarch", supersample=ss), rgb, alpha)
        print(name, view, ss, "sorted", s, "raymarch", m)
        assert m["halo"] < 0.01, (name, view, ss, m, s)
        assert m["extra"] <= 1.2 * s["extra"] + 0.002, (name, view, ss, m, s)
        assert m["rel_rmse"] <= 1.5 * s["rel_rmse"], (name, view, ss, m, s)


@pytest.mark.parametrize("view", ["far", "grazing"])
def test_raymarch_grass(view):
    check("grass", view, 48, 256)


@pytest.mark.slow
def test_raymarch_fur_bunny():
    check("fur_bunny", "far", 48, 512)
