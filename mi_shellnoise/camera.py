"""The project's one camera convention (docs/SCENES.md "Camera convention").

A pinhole camera at ``origin`` looking at ``target``; ``up`` picks the roll; ``fov_y_deg`` is
the full vertical field of view; ``resolution = (width, height)``.

    f = normalize(target - origin),  r = normalize(f x up),  u = r x f     (right-handed)
    Image coordinates (px, py): continuous, (0, 0) is the top-left corner of the image, px
    grows to the right and py downwards; pixel (i, j) (column i, row j, row 0 at the top)
    has its centre at (i + 0.5, j + 0.5).
    The ray through (px, py) has origin ``origin`` and direction
        normalize(f + x r + y u),  x = (2 px / W - 1) tan(fov_y / 2) W / H,
                                   y = (1 - 2 py / H) tan(fov_y / 2)

This is what Mitsuba's ``perspective`` sensor does with ``to_world = look_at(origin, target,
up)``, ``fov_axis = 'y'``, and what OpenGL's ``lookAt`` + ``perspective`` do with the image
read back top row first; tests pin both to this function.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Camera:
    origin: tuple = (0.0, 0.0, 5.0)
    target: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 1.0, 0.0)
    fov_y_deg: float = 40.0
    resolution: tuple = (256, 256)

    @property
    def width(self) -> int:
        return int(self.resolution[0])

    @property
    def height(self) -> int:
        return int(self.resolution[1])

    @property
    def aspect(self) -> float:
        return self.width / self.height

    def basis(self):
        """(right, up, forward) unit vectors of the camera, float64."""
        o, t, up = (np.asarray(v, np.float64) for v in (self.origin, self.target, self.up))
        f = t - o
        f = f / np.linalg.norm(f)
        r = np.cross(f, up)
        r = r / np.linalg.norm(r)
        return r, np.cross(r, f), f

    def ray_directions(self, px, py) -> np.ndarray:
        """Unit ray directions through continuous image coordinates (broadcasts)."""
        r, u, f = self.basis()
        tan = np.tan(np.radians(self.fov_y_deg) / 2)
        x = (2 * np.asarray(px, np.float64) / self.width - 1) * tan * self.aspect
        y = (1 - 2 * np.asarray(py, np.float64) / self.height) * tan
        d = f + x[..., None] * r + y[..., None] * u
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def pixel_rays(self) -> np.ndarray:
        """Directions through every pixel centre, shape (H, W, 3), row 0 at the top."""
        j, i = np.mgrid[0:self.height, 0:self.width]
        return self.ray_directions(i + 0.5, j + 0.5)

    def project(self, x):
        """World points -> (px, py, depth along f); depth <= 0 is behind the camera."""
        r, u, f = self.basis()
        v = np.asarray(x, np.float64) - np.asarray(self.origin, np.float64)
        z = v @ f
        tan = np.tan(np.radians(self.fov_y_deg) / 2)
        with np.errstate(divide="ignore", invalid="ignore"):
            px = ((v @ r) / (z * tan * self.aspect) + 1) * self.width / 2
            py = (1 - (v @ u) / (z * tan)) * self.height / 2
        return px, py, z

    def view_matrix(self) -> np.ndarray:
        """World -> camera (OpenGL: camera looks down -z), 4x4 float64, row-major."""
        r, u, f = self.basis()
        o = np.asarray(self.origin, np.float64)
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = r, u, -f
        m[:3, 3] = -m[:3, :3] @ o
        return m

    def projection_matrix(self, near: float, far: float) -> np.ndarray:
        """OpenGL perspective projection, 4x4 float64, row-major."""
        t = 1.0 / np.tan(np.radians(self.fov_y_deg) / 2)
        m = np.zeros((4, 4))
        m[0, 0], m[1, 1] = t / self.aspect, t
        m[2, 2] = (far + near) / (near - far)
        m[2, 3] = 2 * far * near / (near - far)
        m[3, 2] = -1.0
        return m
