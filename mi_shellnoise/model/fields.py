"""Control fields of the noise (docs/MODEL.md s7): density, orientation, bend, spin, scale, colour.

A field is data, one of:

    constant      a number, or [a, b, c] for vector fields
    expression    "0.5 + 0.5 * sin(4 * x)"  (or a list of 3 for vectors; grammar in ``expr``)
    grid          {type = "grid", file = "d.npy" | values = [...], bounds = [[x0,y0,z0], [x1,y1,z1]]}
                  a low-resolution 3D grid (nx, ny, nz[, 3]) sampled trilinearly, clamped at
                  the border (``np.load(allow_pickle=False)``: never code)
    vertex        {type = "vertex", file = "v.npy" | values = [...]} one value per vertex of the
                  mesh file (before duplicated vertices are merged), interpolated barycentrically
    wind          {type = "wind", direction = [1, 0, 0], strength = 0.6, frequency = 2.0,
                  speed = 1.0, gust = 0.3, time = 0.0}: an orientation that sways with position
                  and time (a named function with parameters)

Fields are evaluated once per shell cell, at its closest surface point P with normal N (the
cell's impulses share them), which is what lets both renderers read them as per-cell arrays.
Angles are in degrees in the scene, radians here.
"""
from __future__ import annotations

import math

import numpy as np

from .expr import Expression, ExpressionError
from .limits import MAX_VALUE

KINDS = {  # field -> (components, default)
    "density": (1, 1.0),
    "orientation": (3, None),
    "bend": (1, 0.0),
    "spin": (1, 0.0),
    "scale": (3, 1.0),
    "colour": (3, 1.0),
}


class FieldError(ValueError):
    """Raised with the field's key (``fields.<name>``) in the message."""


class Field:
    """A parsed field of ``comps`` components; ``eval(P, N, face, bary, t)`` -> (C, comps)."""

    def __init__(self, name: str, spec, comps: int, base_dir: str = ".", n_vertices=None,
                 vertex_map=None, limits=None):
        self.name, self.comps, self.spec = name, comps, spec
        key = f"fields.{name}"
        self.kind = "constant"
        try:
            if isinstance(spec, (int, float)) and not isinstance(spec, bool):
                self.value = np.full(comps, float(spec))
            elif isinstance(spec, str):
                self.kind, self.exprs = "expression", [Expression(spec)] * comps
            elif isinstance(spec, (list, tuple)):
                if len(spec) != comps:
                    raise FieldError(f"{key}: expected {comps} components, got {len(spec)}")
                if all(isinstance(s, (int, float)) and not isinstance(s, bool) for s in spec):
                    self.value = np.asarray(spec, np.float64)
                else:
                    self.kind = "expression"
                    self.exprs = [Expression(s) if isinstance(s, str) else Expression(repr(float(s)))
                                  for s in spec]
            elif isinstance(spec, dict):
                self._from_table(key, spec, base_dir, n_vertices, vertex_map, limits)
            else:
                raise FieldError(f"{key}: expected a number, a list, an expression string or a "
                                 f"table, got {type(spec).__name__}")
        except ExpressionError as e:
            raise FieldError(f"{key}: {e}") from None
        if self.kind == "constant" and not (np.all(np.isfinite(self.value)) and
                                            np.all(np.abs(self.value) <= MAX_VALUE)):
            raise FieldError(f"{key}: expected finite numbers in [{-MAX_VALUE:g}, "
                             f"{MAX_VALUE:g}], got {self.value.tolist()}")

    def _from_table(self, key, spec, base_dir, n_vertices, vertex_map, limits=None):
        kind = spec.get("type")
        allowed = {"grid": {"type", "file", "values", "bounds"},
                   "vertex": {"type", "file", "values"},
                   "wind": {"type", "direction", "strength", "frequency", "speed", "gust",
                            "time"}}
        if not isinstance(kind, str) or kind not in allowed:
            raise FieldError(f"{key}.type: expected one of {sorted(allowed)}, got {kind!r}")
        extra = set(spec) - allowed[kind]
        if extra:
            raise FieldError(f"{key}: unknown key(s) {sorted(extra)} for a {kind} field; "
                             f"allowed: {sorted(allowed[kind])}")
        self.kind = kind
        if kind == "wind":
            if self.comps != 3:
                raise FieldError(f"{key}: a wind field is an orientation (3 components)")
            d = spec.get("direction", (1.0, 0.0, 0.0))
            if not (isinstance(d, (list, tuple)) and len(d) == 3 and all(_is_num(v) for v in d)
                    and all(abs(float(v)) <= MAX_VALUE for v in d)
                    and any(float(v) != 0 for v in d)):
                raise FieldError(f"{key}.direction: expected 3 finite numbers in "
                                 f"[{-MAX_VALUE:g}, {MAX_VALUE:g}], not all 0, got {_show(d)}")
            self.wind = {"direction": np.asarray(d, float)}
            for name, default in (("strength", 0.5), ("frequency", 1.0), ("speed", 1.0),
                                  ("gust", 0.3), ("time", 0.0)):
                self.wind[name] = _number(f"{key}.{name}", spec.get(name, default))
            return
        data = _array(key, spec, base_dir, limits)
        if kind == "grid":
            if "bounds" not in spec:
                raise FieldError(f"{key}.bounds: a grid field needs bounds = [[x0,y0,z0],[x1,y1,z1]]")
            sb = spec["bounds"]
            ok = (isinstance(sb, (list, tuple)) and len(sb) == 2 and all(
                isinstance(r, (list, tuple)) and len(r) == 3 and all(_is_num(v) for v in r)
                for r in sb))
            b = np.asarray(sb, np.float64) if ok else None
            if not ok or not np.all(np.abs(b) <= MAX_VALUE) or not np.all(b[1] > b[0]):
                raise FieldError(f"{key}.bounds: expected [[x0,y0,z0],[x1,y1,z1]] of finite "
                                 f"numbers in [{-MAX_VALUE:g}, {MAX_VALUE:g}] with x1 > x0, "
                                 f"y1 > y0, z1 > z0, got {_show(sb)}")
            if data.ndim == 3 and self.comps == 1:
                data = data[..., None]
            if data.ndim != 4 or data.shape[-1] != self.comps or min(data.shape[:3]) < 1:
                raise FieldError(f"{key}: grid must have shape (nx, ny, nz) or (nx, ny, nz, "
                                 f"{self.comps}), got {data.shape}")
            self.grid, self.bounds = data, b
        else:
            data = data.reshape(len(data), -1) if data.ndim > 1 else data[:, None]
            if n_vertices is not None and len(data) != n_vertices:
                raise FieldError(f"{key}: expected one value per mesh vertex ({n_vertices}), "
                                 f"got {len(data)}")
            if data.shape[1] != self.comps:
                raise FieldError(f"{key}: expected {self.comps} value(s) per vertex, got "
                                 f"{data.shape[1]}")
            if vertex_map is not None:   # file vertices -> merged vertices (mean of a group)
                acc = np.zeros((vertex_map.max() + 1, self.comps))
                cnt = np.zeros(vertex_map.max() + 1)
                np.add.at(acc, vertex_map, data)
                np.add.at(cnt, vertex_map, 1)
                data = acc / np.maximum(cnt, 1)[:, None]
            self.vertex = data
        if not np.all(np.isfinite(data)) or np.any(np.abs(data) > MAX_VALUE):
            raise FieldError(f"{key}: values must be finite numbers in "
                             f"[{-MAX_VALUE:g}, {MAX_VALUE:g}]")

    def eval(self, P, N, faces=None, bary=None, mesh_faces=None, t=None) -> np.ndarray:
        C = len(P)
        if self.kind == "constant":
            return np.broadcast_to(self.value, (C, self.comps)).copy()
        if self.kind == "expression":
            env = dict(x=P[:, 0], y=P[:, 1], z=P[:, 2], nx=N[:, 0], ny=N[:, 1], nz=N[:, 2],
                       t=np.full(C, 0.0 if t is None else t))
            out = np.stack([e(**env) for e in self.exprs], 1)
        elif self.kind == "grid":
            out = trilinear(self.grid, self.bounds, P)
        elif self.kind == "vertex":
            if faces is None:
                raise FieldError(f"fields.{self.name}: a vertex field needs a mesh")
            out = np.einsum("ck,ckj->cj", bary, self.vertex[mesh_faces[faces]])
        else:
            out = wind(P, t if t is not None else self.wind["time"], **{k: v for k, v in
                       self.wind.items() if k != "time"})
        if not np.all(np.isfinite(out)):
            bad = np.nonzero(~np.all(np.isfinite(out), 1))[0][0]
            raise FieldError(f"fields.{self.name}: not finite at x = {P[bad].tolist()} "
                             f"({_show(self.spec)})")
        if np.any(np.abs(out) > MAX_VALUE):
            bad = np.nonzero(np.any(np.abs(out) > MAX_VALUE, 1))[0][0]
            raise FieldError(f"fields.{self.name}: {out[bad].tolist()} at x = {P[bad].tolist()}"
                             f", expected values in [{-MAX_VALUE:g}, {MAX_VALUE:g}]")
        return out


def _is_num(v) -> bool:
    """A finite TOML number (not a bool; an integer too large for a float is not)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def _number(key, v) -> float:
    if not _is_num(v) or abs(float(v)) > MAX_VALUE:
        raise FieldError(f"{key}: expected a finite number in [{-MAX_VALUE:g}, {MAX_VALUE:g}], "
                         f"got {_show(v)}")
    return float(v)


def _show(v, n=60) -> str:
    r = repr(v)
    return r if len(r) <= n else r[:n] + "..."


def _array(key, spec, base_dir, limits=None):
    from .. import files
    if "file" in spec and "values" in spec:
        raise FieldError(f"{key}: give either file or values, not both")
    if "file" in spec:
        if not isinstance(spec["file"], str) or not spec["file"].endswith(".npy"):
            raise FieldError(f"{key}.file: expected a .npy file, got {_show(spec['file'])}")
        try:
            path = files.input_path(base_dir, spec["file"], f"{key}.file", limits=limits)
            data = files.load_npy(path, f"{key}.file", limits=limits)
        except files.FileError as e:
            raise FieldError(str(e)) from None
    elif "values" in spec:
        data = spec["values"]
    else:
        raise FieldError(f"{key}: needs file = \"....npy\" or values = [...]")
    try:
        data = np.asarray(data, np.float64)
    except (ValueError, TypeError):
        raise FieldError(f"{key}: values must be a numeric array") from None
    return data


def trilinear(grid: np.ndarray, bounds: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Trilinear lookup of grid (nx, ny, nz, c) spanning ``bounds`` (node-centred), clamped."""
    n = np.array(grid.shape[:3])
    u = (P - bounds[0]) / (bounds[1] - bounds[0]) * np.maximum(n - 1, 1)
    u = np.clip(u, 0, n - 1)
    i0 = np.minimum(np.floor(u).astype(np.int64), np.maximum(n - 2, 0))
    f = u - i0
    i1 = np.minimum(i0 + 1, n - 1)
    out = 0.0
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                w = ((f[:, 0] if dx else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1])
                     * (f[:, 2] if dz else 1 - f[:, 2]))
                ix = (i1 if dx else i0)[:, 0], (i1 if dy else i0)[:, 1], (i1 if dz else i0)[:, 2]
                out = out + w[:, None] * grid[ix]
    return out


def wind(P, t, direction=(1.0, 0.0, 0.0), strength=0.5, frequency=1.0, speed=1.0, gust=0.3):
    """Wind-like orientation: the base direction swayed by travelling waves of position and time.

    d(x, t) = direction + strength * (sin(2 pi (f x.dhat - speed t)) dhat
                                      + gust * sin(2 pi (1.7 f x.ehat - 1.3 speed t) + 1) ehat)
    with dhat the unit base direction and ehat a unit vector across it (dhat x y, or x). The
    tangent frame projects it onto each cell's tangent plane (orientation = comb direction).
    """
    d = np.asarray(direction, np.float64)
    dh = d / max(np.linalg.norm(d), 1e-300)
    e = np.cross(dh, [0.0, 1.0, 0.0])
    if np.linalg.norm(e) < 1e-6:
        e = np.cross(dh, [1.0, 0.0, 0.0])
    e /= np.linalg.norm(e)
    ph1 = 2 * np.pi * (frequency * (P @ dh) - speed * t)
    ph2 = 2 * np.pi * (1.7 * frequency * (P @ e) - 1.3 * speed * t) + 1.0
    return d[None] + strength * (np.sin(ph1)[:, None] * dh[None]
                                 + gust * np.sin(ph2)[:, None] * e[None])
