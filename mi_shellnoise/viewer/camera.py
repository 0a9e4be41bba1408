"""Orbit and fly navigation over the project's one camera convention (``mi_shellnoise.camera``).

The view is a target, a distance and two angles about the scene's up vector ``u``:

    dir = cos(pitch) (cos(yaw) e1 + sin(yaw) e2) + sin(pitch) u,   origin = target + distance dir

with (e1, e2, u) orthonormal. Orbit turns the angles about the target; fly turns them about
the eye (the target moves) and moves eye and target together. Pitch stays within +-89 deg so
that ``up`` never becomes parallel to the view (the camera convention needs them apart).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..camera import Camera

PITCH_LIMIT = math.radians(89.0)


def _frame(up):
    u = np.asarray(up, np.float64)
    u = u / np.linalg.norm(u)
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = a - (a @ u) * u
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(u, e1), u


@dataclass
class ViewCamera:
    target: np.ndarray
    distance: float
    yaw: float
    pitch: float
    up: np.ndarray
    fov_y_deg: float = 40.0
    resolution: tuple = (256, 256)

    @classmethod
    def from_camera(cls, cam: Camera) -> "ViewCamera":
        o, t = np.asarray(cam.origin, np.float64), np.asarray(cam.target, np.float64)
        e1, e2, u = _frame(cam.up)
        d = o - t
        dist = float(np.linalg.norm(d))
        d = d / dist
        pitch = math.asin(float(np.clip(d @ u, -1.0, 1.0)))
        yaw = math.atan2(float(d @ e2), float(d @ e1))
        v = cls(t, dist, yaw, pitch, u, float(cam.fov_y_deg), tuple(cam.resolution))
        v._exact = cam          # until navigated, the view is exactly this camera (no trig)
        return v

    def direction(self) -> np.ndarray:
        e1, e2, u = _frame(self.up)
        cp = math.cos(self.pitch)
        return cp * (math.cos(self.yaw) * e1 + math.sin(self.yaw) * e2) + math.sin(self.pitch) * u

    @property
    def origin(self) -> np.ndarray:
        return np.asarray(self.target, np.float64) + self.distance * self.direction()

    def camera(self, resolution=None) -> Camera:
        ex = getattr(self, "_exact", None)
        if ex is not None:
            return Camera(ex.origin, ex.target, ex.up, ex.fov_y_deg,
                          tuple(resolution or self.resolution))
        return Camera(tuple(map(float, self.origin)), tuple(map(float, self.target)),
                      tuple(map(float, self.up)), self.fov_y_deg,
                      tuple(resolution or self.resolution))

    # navigation ----------------------------------------------------------------
    def orbit(self, dyaw: float, dpitch: float):
        """Turn about the target (radians)."""
        self._exact = None
        self.yaw = (self.yaw + dyaw) % (2 * math.pi)
        self.pitch = float(np.clip(self.pitch + dpitch, -PITCH_LIMIT, PITCH_LIMIT))

    def look(self, dyaw: float, dpitch: float):
        """Fly: turn about the eye (the target moves on a sphere around it)."""
        eye = self.origin
        self.orbit(dyaw, dpitch)
        self.target = eye - self.distance * self.direction()

    def zoom(self, factor: float):
        """Move the eye towards (factor < 1) or away from the target."""
        self._exact = None
        self.distance = float(np.clip(self.distance * factor, 1e-6, 1e9))

    def pan(self, dx: float, dy: float):
        """Slide eye and target in the image plane, in units of the distance."""
        r, u, _ = self.camera().basis()
        self._exact = None
        self.target = np.asarray(self.target, np.float64) + self.distance * (dx * r + dy * u)

    def fly(self, forward: float, right: float, upward: float):
        """Move eye and target together (world units)."""
        r, _, f = self.camera().basis()
        self._exact = None
        self.target = (np.asarray(self.target, np.float64) + forward * f + right * r
                       + upward * np.asarray(self.up, np.float64))
