"""The baseline a production user picks for fur: the noise's strands as explicit Mitsuba curves
with Mitsuba's ``hair`` BSDF, on the shot's surfaces under its lights, rendered by ``path``.

``baseline_scene(scene, curves_file)`` is that whole Mitsuba scene as a dict for
``mi.load_dict``: the strands of ``curves.strands`` written by ``shellnoise export curves``
(``bsplinecurve``, or ``linearcurve``), the ``hair`` BSDF with the pigment and roughness of the
scene's ``[material]`` hair phase (``model.fibre.HairParams.mitsuba_hair``: the same lobes as
the volumetric ``hair`` phase; Mitsuba's defaults when the scene's phase is another kind), the
body and ``[[object]]`` surfaces, ``[environment]`` and ``[[light]]`` emitters as the
project's own renders get them (``shot.shot_entries``), and the scene's camera
(``render.sensor_dict``). ``curve_scene`` builds the same from parts, for
scenes assembled by hand: any shapes and emitters as Mitsuba dicts or objects.

.. code-block:: python

    from mi_shellnoise import scene as sc
    from mi_shellnoise.mitsuba import curve_baseline
    s = sc.load("validation/scenes/fur_bunny_lit.toml")
    d = curve_baseline.baseline_scene(s, "fur.txt", spp=32)
    img = mi.render(mi.load_dict(d))          # Mitsuba's path, max_depth from [render]
"""
from __future__ import annotations

from ..model.fibre import HairParams
from .render import sensor_dict
from .shot import shot_entries

SHAPE_TYPES = {"bspline": "bsplinecurve", "linear": "linearcurve"}


def hair_params(scene) -> HairParams:
    """The fibre parameters of a scene's [material] phase (Mitsuba's defaults otherwise)."""
    ph = scene.material.phase
    if isinstance(ph, dict) and ph.get("type") == "hair":
        return HairParams.from_dict({k: v for k, v in ph.items() if k != "type"})
    return HairParams()


def curve_scene(curves_file: str, hair: HairParams, camera, spp: int = 16, shapes=None,
                emitters=None, kind: str = "bspline", max_depth: int = -1) -> dict:
    """A Mitsuba scene dict: the curves with the ``hair`` BSDF, ``shapes`` and ``emitters``
    (dicts or objects, e.g. of ``shot.shot_entries``), the camera and ``path``."""
    if kind not in SHAPE_TYPES:
        raise ValueError(f"curve kind: expected one of {tuple(SHAPE_TYPES)}, got {kind!r}")
    d = {"type": "scene", "sensor": sensor_dict(camera, spp),
         "integrator": {"type": "path", "max_depth": int(max_depth)},
         "fur": {"type": SHAPE_TYPES[kind], "filename": str(curves_file),
                 "bsdf": hair.mitsuba_hair()}}
    d.update(shapes or {})
    d.update(emitters or {})
    return d


def baseline_scene(scene, curves_file: str, spp: int | None = None, kind: str = "bspline",
                   max_depth: int | None = None) -> dict:
    """The scene's curve baseline (module docstring); ``max_depth`` defaults to [render]'s
    (Mitsuba's meaning: 2 = direct light only), else -1 (unbounded, Russian roulette), as the
    project's ``shellnoise_path`` reads it."""
    spp = int(spp or scene.render.get("spp", 16))
    md = int(max_depth or scene.render.get("max_depth", -1))
    return curve_scene(curves_file, hair_params(scene), scene.camera, spp, shot_entries(scene),
                       None, kind, md)
