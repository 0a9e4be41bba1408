"""Painting on the surface: brushes that write the per-vertex fields of ``model.fields``.

A painted field is ``{type = "vertex", file = "....npy"}``: one value per vertex **of the mesh
file, in the file's order** (before ``meshes.clean`` merges duplicated vertices; ``Field`` maps
file vertices to merged ones with ``vertex_map`` and averages a group). The painter therefore
works on file vertices: their positions are the merged (world) vertices gathered through
``vertex_map``, so duplicated vertices always receive equal values.

Brushes (a smooth falloff ``w = strength * (1 - (d/r)^2)^2`` inside the radius r):

    density, bend, spin    value <- value + w (target - value)             (scalars)
    scale, colour          the same per component                          (3-vectors)
    orientation (comb)     v <- normalize(v_t + w (dhat_t - v_t)): the comb direction pulled
                           towards the stroke direction, both projected onto the tangent plane

The first stroke on a field starts from the field as it is (a constant, an expression, a grid
or wind evaluated at the vertices), so painting refines what is there.
"""
from __future__ import annotations

from dataclasses import dataclass, field as dc_field

import numpy as np

from ..model.cells import tangent_frame
from ..model.fields import KINDS, Field, _array

BRUSHES = ("density", "orientation", "scale", "colour", "bend", "spin")


@dataclass
class Brush:
    field: str = "density"
    radius: float = 0.2                       # world units
    strength: float = 0.5                     # in [0, 1] per dab
    value: tuple = (1.0, 1.0, 1.0)            # target (density/bend/spin use value[0])

    def __post_init__(self):
        if self.field not in BRUSHES:
            raise ValueError(f"brush field must be one of {BRUSHES}, got {self.field!r}")


def falloff(d: np.ndarray, radius: float) -> np.ndarray:
    x = np.clip(np.asarray(d, np.float64) / max(radius, 1e-300), 0.0, 1.0)
    return (1.0 - x * x) ** 2


@dataclass
class Surface:
    """The painted mesh: world vertices in file order, their normals, and a ray picker."""
    mesh: object
    P: np.ndarray = dc_field(init=False)
    N: np.ndarray = dc_field(init=False)

    def __post_init__(self):
        vmap = self.mesh.metadata.get("vertex_map")
        if vmap is None:
            vmap = np.arange(len(self.mesh.vertices))
        self.vertex_map = np.asarray(vmap)
        self.P = np.asarray(self.mesh.vertices, np.float64)[self.vertex_map]
        self.N = np.asarray(self.mesh.vertex_normals, np.float64)[self.vertex_map]
        self._rays = None

    @property
    def n_file_vertices(self) -> int:
        return len(self.vertex_map)

    def pick(self, origin, direction):
        """First hit of a ray with the mesh (world point), or None."""
        if self._rays is None:
            from trimesh.ray.ray_triangle import RayMeshIntersector
            self._rays = RayMeshIntersector(self.mesh)
        loc, _, _ = self._rays.intersects_location(np.asarray(origin, float)[None],
                                                   np.asarray(direction, float)[None],
                                                   multiple_hits=True)
        if len(loc) == 0:
            return None
        d = np.linalg.norm(loc - np.asarray(origin, float), axis=1)
        return loc[np.argmin(d)]

    def initial(self, name: str, spec, base_dir: str = ".", time=None) -> np.ndarray:
        """The current field ``spec`` at the file vertices, (V_file, comps) float32."""
        comps, default = KINDS[name]
        if spec is None:
            spec = default
        if spec is None:                        # orientation left to the default frame
            return tangent_frame(self.N).astype(np.float32)
        if isinstance(spec, dict) and spec.get("type") == "vertex":
            data = _array(f"fields.{name}", spec, base_dir)
            return np.asarray(data, np.float32).reshape(len(data), comps)
        f = Field(name, spec, comps, base_dir)
        return f.eval(self.P, self.N, t=time).astype(np.float32)


def dab(arr: np.ndarray, surface: Surface, centre, brush: Brush, direction=None) -> int:
    """Apply one dab of ``brush`` at world point ``centre`` to ``arr`` (V_file, comps) in
    place; ``direction`` (world) is the stroke direction for the comb. Returns how many
    vertices it touched."""
    d = np.linalg.norm(surface.P - np.asarray(centre, np.float64), axis=1)
    idx = np.nonzero(d < brush.radius)[0]
    if len(idx) == 0:
        return 0
    w = (np.clip(brush.strength, 0.0, 1.0) * falloff(d[idx], brush.radius))[:, None]
    cur = arr[idx].astype(np.float64)
    if brush.field == "orientation":
        if direction is None or not np.all(np.isfinite(direction)) or \
                np.linalg.norm(direction) == 0:
            return 0
        N = surface.N[idx]
        proj = lambda v: v - np.sum(v * N, 1, keepdims=True) * N     # noqa: E731
        ln = lambda v: np.linalg.norm(v, axis=1, keepdims=True)      # noqa: E731
        dt = proj(np.broadcast_to(np.asarray(direction, np.float64), N.shape))
        ct = proj(cur)
        # a vertex whose direction lies along the normal (or is 0) takes the stroke's
        ct = np.where(ln(ct) > 1e-9, ct / np.maximum(ln(ct), 1e-300), 0.0)
        dt = dt / np.maximum(ln(dt), 1e-300)
        v = ct + w * (dt - ct)
        v = np.where(ln(v) > 1e-6, v / np.maximum(ln(v), 1e-300), dt)
        ok = ln(dt)[:, 0] > 0.5             # the stroke has a tangent component there
        arr[idx[ok]] = v[ok]
        return int(ok.sum())
    comps = arr.shape[1]
    target = np.broadcast_to(np.asarray(brush.value, np.float64)[:comps], (comps,))
    if brush.field == "density":
        target = np.clip(target, 0.0, 1.0)
    if brush.field == "scale":
        target = np.maximum(target, 1e-3)    # scale must stay > 0
    arr[idx] = cur + w * (target - cur)
    return len(idx)


def stroke_line(arr, surface: Surface, points, brush: Brush, spacing: float = 0.25) -> int:
    """Dabs along a polyline of world points, ``spacing * radius`` apart (a stroke)."""
    pts = [np.asarray(p, np.float64) for p in points]
    n = 0
    if len(pts) == 1:
        return dab(arr, surface, pts[0], brush)
    for a, b in zip(pts[:-1], pts[1:]):
        seg = b - a
        L = float(np.linalg.norm(seg))
        steps = max(1, int(np.ceil(L / max(spacing * brush.radius, 1e-12))))
        for k in range(steps):
            n += dab(arr, surface, a + seg * (k / steps), brush, seg)
    return n
