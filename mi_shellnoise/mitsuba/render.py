"""Mitsuba scenes from the project's camera convention, and one-call renders (numpy out)."""
from __future__ import annotations

import mitsuba as mi
import numpy as np

from ..camera import Camera


def sensor_dict(camera: Camera, spp: int = 1, shift=(0.0, 0.0, 0.0)) -> dict:
    """A ``perspective`` sensor equal to ``camera`` (camera.py: look_at, fov_axis y), box
    pixel filter (a sample counts for its own pixel only, as the oracle's ``spp_grid``)."""
    s = np.asarray(shift, np.float64)
    o, t = np.asarray(camera.origin, float) - s, np.asarray(camera.target, float) - s
    return {"type": "perspective", "fov": float(camera.fov_y_deg), "fov_axis": "y",
            "near_clip": 1e-4, "far_clip": 1e7,
            "to_world": mi.ScalarTransform4f().look_at(origin=o.tolist(), target=t.tolist(),
                                                       up=list(map(float, camera.up))),
            "sampler": {"type": "independent", "sample_count": int(spp)},
            "film": {"type": "hdrfilm", "width": camera.width, "height": camera.height,
                     "rfilter": {"type": "box"}, "pixel_format": "rgb",
                     "component_format": "float32"}}


def medium_box(medium, lo, hi) -> dict:
    """A null-BSDF cube over [lo, hi] holding ``medium`` (a dict or object) inside: how volpath
    is given a bounded medium. (A medium attached to the sensor instead renders dense media
    far too dark in Mitsuba 3.9: a uniform slab of sigma_t 1000 came out black.)"""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    T = mi.ScalarTransform4f().translate((0.5 * (lo + hi)).tolist()) @ \
        mi.ScalarTransform4f().scale((0.5 * (hi - lo)).tolist())
    return {"type": "cube", "to_world": T, "bsdf": {"type": "null"}, "interior": medium}


def scene_dict(camera: Camera, spp: int = 1, shift=(0.0, 0.0, 0.0), extra=None) -> dict:
    """Scene with the camera's sensor; ``extra`` entries are added (``_medium``: a medium
    object the sensor sits in)."""
    extra = dict(extra or {})
    sensor = sensor_dict(camera, spp, shift)
    if "_medium" in extra:
        sensor["medium"] = extra.pop("_medium")
    d = {"type": "scene", "sensor": sensor}
    d.update(extra)
    return d


def render(integrator, camera: Camera, spp: int = 1, seed: int = 0, shift=(0.0, 0.0, 0.0),
           extra=None, scene=None) -> np.ndarray:
    """(H, W, 3) float32 image of ``integrator`` (a loaded plugin object)."""
    scene = scene or mi.load_dict(scene_dict(camera, spp, shift, extra))
    img = mi.render(scene, integrator=integrator, spp=spp, seed=seed)
    return np.array(img)[..., :3]
