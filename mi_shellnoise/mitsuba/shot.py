"""Mitsuba objects of a scene file's shot (``mi_shellnoise.shot``): the body and [[object]]
surfaces as ``mi.Mesh`` with their BSDFs, the [environment] as ``constant`` / ``envmap``, every
[[light]] type as its Mitsuba emitter (directional, point, spot, area). Positions are shifted
by the float64 ``shift`` the reference renderer applies to the whole scene (kernels far from
the origin keep their float32 precision)."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

BLACK = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}


def _rgb(v):
    return {"type": "rgb", "value": [float(x) for x in v]}


def mesh(surface, shift=(0.0, 0.0, 0.0), bsdf=None, emitter=None) -> "mi.Mesh":
    """An ``mi.Mesh`` of a ``shot.Surface`` (face normals where it has no vertex normals)."""
    v, f, n = surface.mesh()
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf or surface.bsdf.mitsuba_dict())
    if emitter is not None:
        props["emitter"] = mi.load_dict(emitter)
    m = mi.Mesh(surface.name, len(v), len(f), props=props, has_vertex_normals=n is not None)
    p = mi.traverse(m)
    vs = (np.asarray(v, np.float64) - np.asarray(shift, np.float64)).astype(np.float32)
    p["vertex_positions"] = dr.ravel(mi.Point3f(vs.T))
    p["faces"] = dr.ravel(mi.Vector3u(np.asarray(f, np.uint32).T))
    if n is not None:
        p["vertex_normals"] = dr.ravel(mi.Normal3f(np.asarray(n, np.float32).T))
    p.update()
    return m


def environment_dict(env) -> dict:
    if env.type == "constant":
        return {"type": "constant", "radiance": _rgb(env.radiance)}
    R = np.eye(4)
    R[:3, :3] = env.to_world
    # the pixels the scene checked at load (never Mitsuba's own reading of the file)
    return {"type": "envmap", "bitmap": mi.Bitmap(env.image()), "scale": float(env.scale),
            "to_world": mi.ScalarTransform4f(R.tolist())}


def light_entry(L, shift=(0.0, 0.0, 0.0)):
    s = np.asarray(shift, np.float64)
    if L.type == "directional":
        return {"type": "directional", "direction": [float(x) for x in L.direction],
                "irradiance": _rgb(L.irradiance)}
    if L.type == "point":
        return {"type": "point", "position": (np.asarray(L.position) - s).tolist(),
                "intensity": _rgb(L.irradiance)}
    if L.type == "spot":
        p = np.asarray(L.position, np.float64) - s
        d = np.asarray(L.direction, np.float64)
        up = [0.0, 1.0, 0.0] if abs(d[1]) < 0.99 * np.linalg.norm(d) else [1.0, 0.0, 0.0]
        return {"type": "spot", "intensity": _rgb(L.irradiance),
                "cutoff_angle": float(L.cutoff_angle), "beam_width": float(L.beam_width),
                "to_world": mi.ScalarTransform4f().look_at(origin=p.tolist(),
                                                           target=(p + d).tolist(), up=up)}
    return mesh(L.surface, shift, BLACK, {"type": "area", "radiance": _rgb(L.radiance)})


def shot_entries(scene, shift=(0.0, 0.0, 0.0), lights=True, surfaces=True,
                 environment=True) -> dict:
    """Scene-dict entries of the shot: ``body``, ``object_NAME``, ``environment``,
    ``light{i}`` (what the flags ask for)."""
    out = {}
    if surfaces:
        for srf in scene.surfaces():
            out["body" if srf is scene.body else f"object_{srf.name}"] = mesh(srf, shift)
    if environment and scene.environment is not None:
        out["environment"] = environment_dict(scene.environment)
    if lights:
        for i, L in enumerate(scene.lights):
            out[f"light{i}"] = light_entry(L, shift)
    return out
