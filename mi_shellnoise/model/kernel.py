"""Kernels: sums of 1 to 8 anisotropic Gaussians in kernel space (paper Eq. 1/3, docs/MODEL.md s1).

Gaussian g: offset m_g, rotation R_g (from Euler angles in degrees, R = Rz Ry Rx, i.e. rotate
about x first), scales s_g = (sx, sy, sz) >= 0 with at most one 0 (a sheet: the grass blade),
mass a_g >= 0 (its integral of extinction, Eq. 3's normalized form) and colour c_g (linear rgb).
Kernel space: +z is the surface normal (up), x the tangent T, y the bitangent B.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..layout import MAX_GAUSSIANS


def euler_xyz_deg(angles) -> np.ndarray:
    """Rotation matrices R = Rz(c) Ry(b) Rx(a) of (..., 3) angles in degrees."""
    a, b, c = np.radians(np.asarray(angles, np.float64)).T
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    z, o = np.zeros_like(a), np.ones_like(a)
    rx = np.stack([np.stack([o, z, z], -1), np.stack([z, ca, -sa], -1), np.stack([z, sa, ca], -1)], -2)
    ry = np.stack([np.stack([cb, z, sb], -1), np.stack([z, o, z], -1), np.stack([-sb, z, cb], -1)], -2)
    rz = np.stack([np.stack([cc, -sc, z], -1), np.stack([sc, cc, z], -1), np.stack([z, z, o], -1)], -2)
    return rz @ ry @ rx


@dataclass
class Kernel:
    offset: np.ndarray      # (G, 3)
    rotation: np.ndarray    # (G, 3, 3)
    scale: np.ndarray       # (G, 3)
    mass: np.ndarray        # (G,)
    colour: np.ndarray      # (G, 3)

    def __post_init__(self):
        self.offset = np.asarray(self.offset, np.float64).reshape(-1, 3)
        G = len(self.offset)
        self.rotation = np.asarray(self.rotation, np.float64).reshape(G, 3, 3)
        self.scale = np.asarray(self.scale, np.float64).reshape(G, 3)
        self.mass = np.asarray(self.mass, np.float64).reshape(G)
        self.colour = np.asarray(self.colour, np.float64).reshape(G, 3)
        problems = self.problems()
        if problems:
            raise ValueError("; ".join(problems))

    def __len__(self):
        return len(self.offset)

    def problems(self) -> list[str]:
        """What is wrong with this kernel, as messages naming the Gaussian and the field."""
        out = []
        if not 1 <= len(self) <= MAX_GAUSSIANS:
            out.append(f"a kernel has 1 to {MAX_GAUSSIANS} Gaussians, got {len(self)}")
        for g in range(len(self)):
            for name in ("offset", "scale", "mass", "colour"):
                v = np.atleast_1d(getattr(self, name)[g])
                if not np.all(np.isfinite(v)):
                    out.append(f"gaussian {g}: {name} must be finite, got {v.tolist()}")
            if np.any(self.scale[g] < 0):
                out.append(f"gaussian {g}: scales must be >= 0, got {self.scale[g].tolist()}")
            if np.sum(self.scale[g] == 0) > 1:
                out.append(f"gaussian {g}: at most one scale may be 0 (a sheet), got "
                           f"{self.scale[g].tolist()}")
            if self.mass[g] < 0:
                out.append(f"gaussian {g}: mass must be >= 0, got {self.mass[g]}")
            if np.any(self.colour[g] < 0):
                out.append(f"gaussian {g}: colour must be >= 0, got {self.colour[g].tolist()}")
        return out

    @staticmethod
    def from_params(gaussians) -> "Kernel":
        """From a list of dicts with keys offset, rotation (Euler XYZ degrees), scales, mass,
        colour (the scene format's ``[[shell.kernel]]`` tables; a colour may be one number:
        grey)."""
        gs = list(gaussians)
        if not gs:
            raise ValueError(f"a kernel has 1 to {MAX_GAUSSIANS} Gaussians, got 0")
        return Kernel([g.get("offset", (0, 0, 0)) for g in gs],
                      euler_xyz_deg([g.get("rotation", (0, 0, 0)) for g in gs]),
                      [g["scales"] for g in gs], [g.get("mass", 1.0) for g in gs],
                      [np.broadcast_to(np.asarray(g.get("colour", (1, 1, 1)), np.float64), (3,))
                       for g in gs])

    def extent(self, truncation: float = 3.0) -> float:
        """Radius around the impulse (kernel space) holding every truncated Gaussian."""
        return float(np.max(np.linalg.norm(self.offset, axis=1)
                            + truncation * np.max(self.scale, axis=1)))
