"""More noises in one shot: ``[[noise]]`` tables place another scene file's shell (its mesh,
shell, fields, material and body) into a scene, e.g. a furred character in a meadow.

    [[noise]]
    scene = "fur_bunny_lit"     # a packaged scene's name, or a file under the scene's folder
    scale = 0.03                # uniform; then rotate (Euler XYZ degrees), then translate
    rotate = [0.0, 30.0, 0.0]
    translate = [-166.0, 1.1, 168.0]

The guest keeps its look at any ``scale``: its Gaussians are mapped by the placement (means,
L Sigma L^T, masses x |det L|: the same material over the mapped volume) and its density is
divided by ``scale``, so every optical depth through it is the unscaled one (a volume's
extinction goes as 1/length, a sheet's surface density is unchanged). Its fields are
evaluated in its own mesh's space, before the placement. Only its noise and body come in:
its camera, lights, environment, objects and render settings are the host's. Only the
production path tracer renders several noises; other renderers refuse a scene with guests.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .checks import SceneError, require_number, require_vector
from .model.kernel import euler_xyz_deg
from .model.limits import MAX_COORD

KEYS = {"scene", "scale", "rotate", "translate"}
SCALE_RANGE = (1e-6, 1e6)


@dataclass
class Guest:
    """A placed noise: the guest ``scene`` (a ``scene.Scene`` with a mesh), its uniform
    ``scale`` and ``to_world`` (4x4, the guest's space to the host's), named ``where``."""
    scene: object
    scale: float
    to_world: np.ndarray
    where: str

    @property
    def density_scale(self) -> float:
        """The factor on the mapped density that keeps every optical depth unscaled."""
        return 1.0 / self.scale

    def body(self):
        """The guest's body (``shot.Surface``) in the host's space, or None when not drawn."""
        b = self.scene.body
        if b is None:
            return None
        from . import shot
        M = self.to_world

        def load():
            import trimesh
            m = b.loader()
            return trimesh.Trimesh(np.asarray(m.vertices, np.float64) @ M[:3, :3].T + M[:3, 3],
                                   np.asarray(m.faces), process=False)
        name = self.where.replace("[", "").replace("]", "") + "_body"
        return shot.Surface(name, b.bsdf, b.smooth, loader=load)


def placement(path, where: str, entry: dict) -> tuple[float, np.ndarray]:
    """(scale, 4x4 to_world) of a ``[[noise]]`` table: scale, then rotate, then translate."""
    s = float(require_number(path, f"{where}.scale", entry.get("scale", 1.0), *SCALE_RANGE))
    rot = require_vector(path, f"{where}.rotate", entry.get("rotate", [0.0, 0.0, 0.0]),
                         lo=-360.0, hi=360.0)
    t = require_vector(path, f"{where}.translate", entry.get("translate", [0.0, 0.0, 0.0]),
                       lo=-MAX_COORD, hi=MAX_COORD)
    M = np.eye(4)
    M[:3, :3] = s * euler_xyz_deg(np.asarray(rot, np.float64))
    M[:3, 3] = t
    return s, M


def scene_name(path, where: str, entry: dict) -> str:
    """The ``scene`` key: a packaged scene's name or a file name (a string)."""
    v = entry.get("scene")
    if not isinstance(v, str) or not v.strip():
        raise SceneError(f"{path}: {where}.scene: expected a packaged scene's name or a "
                         f"scene file under the scene's folder, got {v!r}")
    return v


def check_guest(path, where: str, guest_scene) -> None:
    """A guest is a procedural shell (the scene module refuses guests of guests)."""
    if guest_scene.mesh is None:
        raise SceneError(f"{path}: {where}.scene: {guest_scene.path} has no [mesh]: a "
                         "placed noise must be a procedural shell")


def refuse(scene, renderer: str) -> None:
    """One line for a renderer that draws one noise only."""
    if getattr(scene, "guests", None):
        raise SceneError(f"{scene.path}: noise: {len(scene.guests)} placed noise"
                         f"{'s' if len(scene.guests) > 1 else ''} ([[noise]]): {renderer} "
                         "renders one noise only; the production path tracer (`shellnoise "
                         "reference`, method path) renders them all")

