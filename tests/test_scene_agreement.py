"""A scene file means one image: every packaged scene (mi_shellnoise/scenes/*.toml) rendered at
its defaults by every realtime method (with the scene's shot, as `shellnoise realtime` does) and
by the reference (`shellnoise reference`'s auto method) agrees in mean over the noise region.

The noise region: the pixels the noise reaches at all (the sorted frame's alpha > ``COVER``;
alpha does not depend on the noise's colours). The region means agree within ``TOL`` (relative;
instancing, opaque shapes without transparency, within ``TOL_INSTANCING``). The test shows it
can fail: the frame without its noise (the surfaces and background alone) and, where the scene
has no emitter, the frame whose noise is given no emission (the black silhouette a closed mesh
got before the realtime shading followed the reference's emission rule) are both outside the
tolerance on every scene.
"""
import glob
import os

import numpy as np
import pytest

pytest.importorskip("moderngl")
pytest.importorskip("mitsuba")

from mi_shellnoise import scene as scene_mod  # noqa: E402
from mi_shellnoise.model.gaussian import GaussianSet  # noqa: E402
from realtime.renderer import METHODS, Renderer  # noqa: E402

SCENE_DIR = os.path.join(os.path.dirname(scene_mod.__file__), "scenes")
NAMES = sorted(os.path.splitext(os.path.basename(p))[0]
               for p in glob.glob(os.path.join(SCENE_DIR, "*.toml")))
HEAVY = {"fur_bunny", "fur_bunny_lit"}       # 815k Gaussians: minutes on llvmpipe
# production-only scenes: more Gaussians than memory holds (the reference's path method
# generates them as its rays reach them); the realtime renderers refuse them in one line
PRODUCTION_ONLY = {"meadow"}
RES = 32
SPP = 16
COVER = 0.02
TOL = 0.5
TOL_INSTANCING = 0.6


def _empty():
    z = np.zeros((0, 3))
    return GaussianSet(z, np.zeros((0, 3, 3)), z, np.zeros(0), z)


def region_mean(img, region):
    return float(img[region][..., :3].mean())


def agreement(name):
    """(reference mean, {method: mean}, {failure mode: mean}) over the noise region."""
    sc = scene_mod.load(os.path.join(SCENE_DIR, name + ".toml")).with_camera(
        resolution=(RES, RES))
    from mi_shellnoise.mitsuba.reference import Reference
    ref = Reference(sc).render(SPP, 0)
    r = Renderer(sc.noise(), sc.camera, sc.background, shot=sc)
    frames = {m: r.render(m) for m in METHODS}
    region = frames["sorted"][..., 3] > COVER
    assert region.sum() >= 16, (name, int(region.sum()))
    bad = {"no noise": region_mean(Renderer(_empty(), sc.camera, sc.background, shot=sc,
                                            ctx=r.ctx).render("sorted"), region)}
    if r.lighting is not None and not sc.has_emitters:
        r.lighting.emission = 0.0
        bad["no emission"] = region_mean(r.render("sorted"), region)
    return (float(ref[region].mean()), {m: region_mean(f, region) for m, f in frames.items()},
            bad)


def check(name):
    want, got, bad = agreement(name)
    rel = lambda v: abs(v - want) / max(want, 1e-6)     # noqa: E731
    print(name, "reference", round(want, 4), {m: round(rel(v), 3) for m, v in got.items()},
          {k: round(rel(v), 3) for k, v in bad.items()})
    for m, v in got.items():
        assert rel(v) <= (TOL_INSTANCING if m == "instancing" else TOL), (name, m, v, want)
    for k, v in bad.items():
        assert rel(v) > max(TOL, TOL_INSTANCING), (name, k, v, want)


@pytest.mark.parametrize("name", [n for n in NAMES if n not in HEAVY | PRODUCTION_ONLY])
def test_scene_defaults_agree(name):
    check(name)


@pytest.mark.parametrize("name", sorted(PRODUCTION_ONLY))
def test_production_only_scenes_are_refused_by_the_realtime_renderers(name):
    sc = scene_mod.load(os.path.join(SCENE_DIR, name + ".toml"))
    with pytest.raises(scene_mod.SceneError, match="cell_size"):     # its 1e8 blades
        Renderer(sc.noise(), sc.camera, sc.background, shot=sc)
    if sc.guests:                                                    # and its placed noises
        with pytest.raises(scene_mod.SceneError, match="renders one noise only"):
            Renderer(scene_mod.load(scene_mod.example_scene("grass")).noise(), sc.camera,
                     sc.background, shot=sc)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(HEAVY))
def test_heavy_scene_defaults_agree(name):
    check(name)


def test_every_packaged_scene_is_covered():
    assert set(NAMES) >= HEAVY and len(NAMES) >= 7, NAMES
