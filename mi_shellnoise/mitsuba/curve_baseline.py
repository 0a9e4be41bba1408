"""The baseline a production user picks for fur: the noise's strands as explicit Mitsuba curves
with Mitsuba's ``hair`` BSDF, on the shot's surfaces under its lights, rendered by ``path``.

``baseline_scene(scene, curves_file)`` is that whole Mitsuba scene as a dict for
``mi.load_dict``: the strands of ``curves.strands`` written by ``shellnoise export curves``
(``bsplinecurve``, or ``linearcurve``), the ``hair`` BSDF with the pigment and roughness of the
scene's ``[material]`` hair phase (``model.fibre.HairParams.mitsuba_hair``: the same lobes as
the volumetric ``hair`` phase; Mitsuba's defaults when the scene's phase is another kind), the
body and ``[[object]]`` surfaces, ``[environment]`` and ``[[light]]`` emitters, and the
scene's camera (``render.sensor_dict``). ``curve_scene`` builds the same from parts, for
scenes assembled by hand: any shapes and emitters as Mitsuba dicts or objects.

.. code-block:: python

    from mi_shellnoise import scene as sc
    from mi_shellnoise.mitsuba import curve_baseline
    s = sc.load("validation/scenes/fur_bunny_lit.toml")
    d = curve_baseline.baseline_scene(s, "fur.txt", spp=32)
    img = mi.render(mi.load_dict(d))          # Mitsuba's path, max_depth from [render]
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..model.fibre import HairParams
from .render import sensor_dict

SHAPE_TYPES = {"bspline": "bsplinecurve", "linear": "linearcurve"}


def hair_params(scene) -> HairParams:
    """The fibre parameters of a scene's [material] phase (Mitsuba's defaults otherwise)."""
    ph = scene.material.phase
    if isinstance(ph, dict) and ph.get("type") == "hair":
        return HairParams.from_dict({k: v for k, v in ph.items() if k != "type"})
    return HairParams()


def mesh_shape(name, vertices, faces, normals=None, bsdf=None, emitter=None) -> mi.Mesh:
    """A Mitsuba triangle mesh from numpy arrays (world space), with a BSDF / area emitter
    given as dicts or objects."""
    props = mi.Properties()
    if bsdf is not None:
        props["bsdf"] = mi.load_dict(bsdf) if isinstance(bsdf, dict) else bsdf
    if emitter is not None:
        props["emitter"] = mi.load_dict(emitter) if isinstance(emitter, dict) else emitter
    v = np.ascontiguousarray(vertices, np.float32)
    f = np.ascontiguousarray(faces, np.uint32)
    m = mi.Mesh(name, len(v), len(f), props, has_vertex_normals=normals is not None)
    p = mi.traverse(m)
    p["vertex_positions"] = dr.ravel(mi.Point3f(*v.T))
    p["faces"] = dr.ravel(mi.Vector3u(*f.T))
    if normals is not None:
        p["vertex_normals"] = dr.ravel(mi.Normal3f(*np.ascontiguousarray(normals, np.float32).T))
    p.update()
    return m


def _rgb(v):
    return {"type": "rgb", "value": [float(x) for x in v]}


def shot_shapes_and_emitters(scene) -> tuple[dict, dict]:
    """The shot around the noise as Mitsuba scene entries: surfaces (body, [[object]]) and
    emitters ([environment], [[light]])."""
    shapes, emitters = {}, {}
    for s in scene.surfaces():
        shapes[f"surface_{s.name}"] = mesh_shape(s.name, s.vertices, s.faces, s.normals,
                                                 s.bsdf.mitsuba_dict())
    env = scene.environment
    if env is not None:
        if env.type == "constant":
            emitters["environment"] = {"type": "constant", "radiance": _rgb(env.radiance)}
        else:
            R = np.eye(4)
            R[:3, :3] = env.to_world
            emitters["environment"] = {"type": "envmap", "filename": env.file,
                                       "scale": float(env.scale),
                                       "to_world": mi.ScalarTransform4f(R.tolist())}
    for i, L in enumerate(scene.lights):
        k = f"light{i}"
        if L.type == "directional":
            emitters[k] = {"type": "directional", "direction": [float(x) for x in L.direction],
                           "irradiance": _rgb(L.irradiance)}
        elif L.type == "point":
            emitters[k] = {"type": "point", "position": [float(x) for x in L.position],
                           "intensity": _rgb(L.irradiance)}
        elif L.type == "spot":
            p = np.asarray(L.position, float)
            emitters[k] = {"type": "spot", "intensity": _rgb(L.irradiance),
                           "cutoff_angle": float(L.cutoff_angle),
                           "beam_width": float(L.beam_width),
                           "to_world": mi.ScalarTransform4f().look_at(
                               origin=p.tolist(), target=(p + np.asarray(L.direction)).tolist(),
                               up=_any_up(L.direction))}
        else:
            s = L.surface
            shapes[k] = mesh_shape(k, s.vertices, s.faces, s.normals,
                                   {"type": "diffuse", "reflectance": _rgb((0, 0, 0))},
                                   {"type": "area", "radiance": _rgb(L.radiance)})
    return shapes, emitters


def _any_up(d):
    d = np.asarray(d, float) / np.linalg.norm(d)
    up = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    return up.tolist()


def curve_scene(curves_file: str, hair: HairParams, camera, spp: int = 16, shapes=None,
                emitters=None, kind: str = "bspline", max_depth: int = 8) -> dict:
    """A Mitsuba scene dict: the curves with the ``hair`` BSDF, ``shapes`` and ``emitters``
    (dicts or objects, e.g. of ``shot_shapes_and_emitters``), the camera and ``path``."""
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
    (Mitsuba's meaning: 2 = direct light only) else 8."""
    shapes, emitters = shot_shapes_and_emitters(scene)
    spp = int(spp or scene.render.get("spp", 16))
    md = int(max_depth or scene.render.get("max_depth", 8))
    return curve_scene(curves_file, hair_params(scene), scene.camera, spp, shapes, emitters,
                       kind, md)
