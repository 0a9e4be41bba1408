"""The rest of a production shot around the noise: the body under the shell, props, the
environment and the lights, as plain Python / numpy data (no Mitsuba, no OpenGL).

Scene tables (docs/SCENES.md shows them in a full example):

    [body]          the shell's own mesh drawn as an opaque surface: visible (default: true
                    when the mesh is closed), bsdf
    [[object]]      more surfaces: name, file | shape = "plane"|"sphere"|"torus"|"cube" with
                    size/divisions | radius/subdivisions | major_radius/minor_radius | size;
                    scale, rotate (Euler XYZ degrees), translate (applied in that order),
                    smooth (vertex normals; default true for files, spheres, tori), bsdf
    bsdf            { type = "diffuse", reflectance } | { type = "plastic", reflectance,
                    roughness, ior } | { type = "conductor", reflectance, roughness }
    [environment]   type = "constant" with radiance = [r, g, b] | type = "envmap" with
                    file = "sky.exr" (lat-long, Mitsuba's ``envmap`` convention), scale,
                    rotate (degrees)
    [[light]]       type = "directional" (direction, irradiance) | "point" (position,
                    intensity) | "spot" (position, target or direction, intensity,
                    cutoff_angle, beam_width in degrees) | "area" (an [[object]]-like shape
                    that emits radiance on the side its normals face)

The renderers consume ``Scene.body``, ``Scene.objects``, ``Scene.environment`` and
``Scene.lights``: ``Surface`` (world-space triangles, optional vertex normals, a ``Bsdf``),
``Environment`` and ``Light``. Meshes are built lazily on first use (``Surface.mesh``), so
loading a scene stays cheap; parameters are validated when the scene is loaded.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import files, resources
from .checks import SceneError, check_keys, require_number, require_vector
from .model import meshes
from .model.kernel import euler_xyz_deg
from .model.limits import MAX_COORD, MAX_RADIANCE

MESH_KEYS = {"file", "shape", "size", "divisions", "radius", "subdivisions", "major_radius",
             "minor_radius", "scale", "rotate", "translate", "smooth"}
BODY_KEYS = {"visible", "bsdf"}
OBJECT_KEYS = MESH_KEYS | {"name", "bsdf"}
ENVIRONMENT_KEYS = {"type", "radiance", "file", "scale", "rotate"}
LIGHT_KEYS = {
    "directional": {"type", "direction", "irradiance"},
    "point": {"type", "position", "intensity", "irradiance"},
    "spot": {"type", "position", "target", "direction", "intensity", "cutoff_angle",
             "beam_width"},
    "area": {"type", "radiance"} | MESH_KEYS,
}
ALL_LIGHT_KEYS = set().union(*LIGHT_KEYS.values())
BSDF_KEYS = {"diffuse": {"type", "reflectance"},
             "plastic": {"type", "reflectance", "roughness", "ior"},
             "conductor": {"type", "reflectance", "roughness"}}
OBJECT_SHAPES = ("plane", "sphere", "torus", "cube")
MAX_ENV_SIDE = 16384       # an envmap's width and height (pixels)


def _first_line(e) -> str:
    text = str(e).strip().splitlines()
    return text[0][:160] if text else type(e).__name__


def _err(path, key, msg):
    return SceneError(f"{path}: {key}: {msg}")


# --------------------------------------------------------------------------- data

@dataclass
class Bsdf:
    """A surface's reflectance model, renderer-neutral. ``reflectance`` is the diffuse albedo
    (diffuse, plastic) or the specular colour (conductor); ``roughness`` is the GGX alpha
    (0: smooth); ``ior`` the plastic's coating index."""
    type: str = "diffuse"
    reflectance: tuple = (0.5, 0.5, 0.5)
    roughness: float = 0.0
    ior: float = 1.5

    def mitsuba_dict(self) -> dict:
        """The equivalent Mitsuba BSDF as a plain dict (``mi.load_dict`` reads it)."""
        rgb = {"type": "rgb", "value": [float(v) for v in self.reflectance]}
        a = float(self.roughness)
        if self.type == "diffuse":
            return {"type": "diffuse", "reflectance": rgb}
        if self.type == "plastic":
            if a == 0:
                return {"type": "plastic", "diffuse_reflectance": rgb, "int_ior": self.ior}
            return {"type": "roughplastic", "diffuse_reflectance": rgb, "alpha": a,
                    "int_ior": self.ior, "distribution": "ggx"}
        d = {"type": "conductor" if a == 0 else "roughconductor", "material": "none",
             "specular_reflectance": rgb}
        if a > 0:
            d.update(alpha=a, distribution="ggx")
        return d


@dataclass
class Surface:
    """An opaque surface: world-space triangles, built on first use by ``mesh()``."""
    name: str
    bsdf: Bsdf | None
    smooth: bool = True
    loader: object = field(default=None, repr=False)
    _mesh: object = field(default=None, repr=False)

    def mesh(self):
        """(vertices (N, 3) float64, faces (M, 3) int64, normals (N, 3) float64 or None: the
        renderer uses face normals), world space."""
        if self._mesh is None:
            m = self.loader()
            v = np.asarray(m.vertices, np.float64)
            f = np.asarray(m.faces, np.int64)
            n = _vertex_normals(m) if self.smooth else None
            self._mesh = (v, f, n)
        return self._mesh

    @property
    def vertices(self):
        return self.mesh()[0]

    @property
    def faces(self):
        return self.mesh()[1]

    @property
    def normals(self):
        return self.mesh()[2]

    def bounds(self):
        v = self.vertices
        return v.min(0), v.max(0)


def _vertex_normals(m) -> np.ndarray:
    """Unit vertex normals (trimesh's); where the faces around a vertex cancel (a vertex
    normal of zero length), the normal of its first face, so that no renderer normalizes 0."""
    n = np.array(m.vertex_normals, np.float64)
    bad = np.linalg.norm(n, axis=1) < 0.5
    if bad.any():
        f = np.asarray(m.faces, np.int64)
        rows, cols = np.nonzero(np.isin(f, np.nonzero(bad)[0]))   # row-major: first face first
        vert, at = np.unique(f[rows, cols], return_index=True)
        n[vert] = np.asarray(m.face_normals, np.float64)[rows[at]]
    return n


@dataclass
class Environment:
    """Light from infinitely far away, also what escaping rays see. ``constant``: radiance
    (rgb); ``envmap``: a lat-long EXR in Mitsuba's ``envmap`` convention (direction d in the
    map's frame: u = atan2(d.x, -d.z) / 2 pi mod 1, v = acos(d.y) / pi, row 0 at the top),
    times ``scale``, turned by ``rotate`` (Euler XYZ degrees, the map's to_world)."""
    type: str = "constant"
    radiance: tuple = (1.0, 1.0, 1.0)
    file: str | None = None
    scale: float = 1.0
    rotate: tuple = (0.0, 0.0, 0.0)
    _image: object = field(default=None, repr=False)

    @property
    def to_world(self) -> np.ndarray:
        """3x3 rotation from the map's frame to the world."""
        return euler_xyz_deg(np.asarray(self.rotate, float)[None])[0]

    def image(self) -> np.ndarray:
        """(H, W, 3) float32 linear radiance before ``scale`` (constant: 1 x 1)."""
        if self._image is None:
            if self.type == "constant":
                self._image = np.asarray(self.radiance, np.float32).reshape(1, 1, 3)
            else:
                self.load(str(self.file))
        return self._image

    def load(self, where: str, settings=None) -> np.ndarray:
        """Read and check the envmap: its header first (at most ``MAX_ENV_SIDE`` a side, its
        decoding within the memory budget of ``settings``), then its values (finite, >= 0,
        times ``scale`` at most ``MAX_RADIANCE``, not all zero); ``SceneError``-like
        ``ValueError`` naming ``where`` otherwise."""
        from .imageio import exr_info, read_channels
        from .model.limits import MAX_RADIANCE
        from .memory import ResourceError, check_need, fmt
        try:
            w, h, names = exr_info(self.file)
        except (OSError, RuntimeError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{where}: {self.file}: not a readable OpenEXR image "
                             f"({_first_line(e)})") from None
        chans = (["R", "G", "B"] if {"R", "G", "B"} <= set(names) else ["Y"] if "Y" in names
                 else names if len(names) == 1 else [])
        if not chans:
            raise ValueError(f"{where}: {self.file}: channels {names}; expected R, G, B (or "
                             "one channel: grey)")
        if not (1 <= w <= MAX_ENV_SIDE and 1 <= h <= MAX_ENV_SIDE):
            raise ValueError(f"{where}: {self.file}: its header claims {w}x{h} pixels; "
                             f"expected at most {MAX_ENV_SIDE} a side")
        try:   # OpenEXR's arrays, their stack and the float32 copy kept
            check_need(3 * 4.0 * w * h * max(len(names), 3), f"{self.file} ({w}x{h}, "
                       f"{fmt(4.0 * w * h * len(names))} of pixels)", where, settings)
        except ResourceError as e:
            raise ValueError(str(e)) from None
        try:
            img, _ = read_channels(self.file, chans)
        except (OSError, RuntimeError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{where}: {self.file}: cannot decode it ({_first_line(e)})") \
                from None
        img = np.ascontiguousarray(np.broadcast_to(img[..., :3], (h, w, 3)), np.float32)
        self._check_values(img, where, MAX_RADIANCE)
        self._image = img
        return img

    def _check_values(self, img, where, cap):
        bad = ~np.isfinite(img)
        if bad.any():
            j, i, _ = np.argwhere(bad)[0]
            raise ValueError(f"{where}: {self.file}: {int(bad.sum())} non-finite values (first "
                             f"at pixel ({i}, {j})); expected finite radiance >= 0")
        if img.min() < 0:
            j, i, _ = np.argwhere(img < 0)[0]
            raise ValueError(f"{where}: {self.file}: {int((img < 0).sum())} negative values "
                             f"(first at pixel ({i}, {j}): {img[j, i].tolist()}); expected "
                             "radiance >= 0")
        if img.max() * self.scale > cap:
            raise ValueError(f"{where}: {self.file}: radiance up to {img.max() * self.scale:.3g}"
                             f" (x environment.scale); expected at most {cap:g}")
        if not img.max() > 0:
            raise ValueError(f"{where}: {self.file}: every pixel is 0 (a black sky lights "
                             "nothing); expected some radiance, or remove [environment]")

    def __getstate__(self):
        """Pickled (to farm workers) without its pixels: a worker reads the file itself."""
        return dict(self.__dict__, _image=None) if self.type == "envmap" else self.__dict__

    def eval(self, directions) -> np.ndarray:
        """Radiance arriving from world directions (N, 3) (pointing away from the scene):
        nearest texel, for previews and tests; renderers interpolate."""
        d = np.asarray(directions, np.float64).reshape(-1, 3)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        if self.type == "constant":
            return np.broadcast_to(np.asarray(self.radiance, np.float64), d.shape).copy()
        loc = d @ self.to_world            # rows: R^T d
        img = self.image()
        h, w = img.shape[:2]
        u = np.mod(np.arctan2(loc[:, 0], -loc[:, 2]) / (2 * np.pi), 1.0)
        v = np.arccos(np.clip(loc[:, 1], -1, 1)) / np.pi
        i = np.clip((u * w).astype(int), 0, w - 1)
        j = np.clip((v * h).astype(int), 0, h - 1)
        return img[j, i].astype(np.float64) * self.scale


@dataclass
class Light:
    """A light of [[light]]. ``irradiance`` holds the directional irradiance (W/m^2) or the
    point / spot intensity (W/sr); ``radiance`` an area light's; ``surface`` its shape."""
    type: str = "directional"
    direction: tuple = (0.0, -1.0, 0.0)
    position: tuple = (0.0, 0.0, 0.0)
    irradiance: tuple = (1.0, 1.0, 1.0)
    cutoff_angle: float = 20.0             # spot: degrees, full falloff at this half-angle
    beam_width: float | None = None        # spot: degrees, full intensity inside (default 3/4)
    radiance: tuple = (1.0, 1.0, 1.0)      # area
    surface: Surface | None = None         # area

    @property
    def intensity(self):
        return self.irradiance


# --------------------------------------------------------------------------- parsing

def _vec(path, key, v, n=3, allow_scalar=False, lo=None, hi=None):
    # every number in a float32-safe range: radiances (lo = 0) up to MAX_RADIANCE, the rest
    # (positions, directions, angles) within +-MAX_COORD; the range named is the one enforced
    cap = MAX_RADIANCE if lo == 0.0 and hi is None else MAX_COORD
    return require_vector(path, key, v, n, allow_scalar=allow_scalar,
                          lo=-cap if lo is None else max(lo, -cap),
                          hi=cap if hi is None else min(hi, cap))


def _num(path, key, v, lo=-math.inf, hi=math.inf, lo_open=False, integer=False):
    return float(require_number(path, key, v, max(lo, -MAX_COORD), min(hi, MAX_COORD), lo_open,
                                integer))


def _input(path, key, base_dir, name, settings=None):
    """A file the shot names, inside the scene's sandbox (``files.input_path`` under
    ``settings``)."""
    try:
        return files.input_path(base_dir, name, f"{path}: {key}", limits=resources.Limits(settings))
    except files.FileError as e:
        raise SceneError(str(e)) from None


def _bool(path, key, v):
    if not isinstance(v, bool):
        raise _err(path, key, f"expected true or false, got {v!r}")
    return v


def _keys(path, where, table, allowed):
    check_keys(path, where, table, allowed)


def parse_bsdf(path, where, spec, default_reflectance=(0.5, 0.5, 0.5)) -> Bsdf:
    """``bsdf = {type = ..., ...}`` (or a type name) -> Bsdf."""
    if spec is None:
        return Bsdf("diffuse", tuple(default_reflectance))
    if isinstance(spec, str):
        spec = {"type": spec}
    if not isinstance(spec, dict):
        raise _err(path, where, f"expected a table {{type = \"diffuse\", reflectance = [r, g, "
                   f"b]}}, got {spec!r}")
    typ = spec.get("type", "diffuse")
    if typ not in BSDF_KEYS:
        raise _err(path, f"{where}.type", f"expected one of {', '.join(BSDF_KEYS)}, got {typ!r}")
    _keys(path, where, spec, BSDF_KEYS[typ])
    refl = _vec(path, f"{where}.reflectance", spec.get("reflectance", default_reflectance),
                allow_scalar=True, lo=0.0, hi=1.0)
    rough = _num(path, f"{where}.roughness", spec.get("roughness", 0.0), 0.0, 1.0)
    ior = _num(path, f"{where}.ior", spec.get("ior", 1.5), 1.0, 4.0, lo_open=True)
    return Bsdf(typ, refl, rough, ior)


def _box(size=(1.0, 1.0, 1.0)):
    import trimesh
    return meshes.clean(trimesh.creation.box(extents=[float(s) for s in size]), "cube")


def check_mesh_table(path, where, m, shapes=OBJECT_SHAPES):
    """Validate the geometry keys of a mesh-like table (no file access)."""
    if "file" in m and "shape" in m:
        raise _err(path, where, "give either file = \"...\" or shape = \"...\", not both")
    if "file" in m:
        if not isinstance(m["file"], str):
            raise _err(path, f"{where}.file", f"expected a file name, got {m['file']!r}")
    elif "shape" in m:
        if m["shape"] not in shapes:
            raise _err(path, f"{where}.shape", f"expected one of {list(shapes)}, got "
                       f"{m['shape']!r}")
    else:
        raise _err(path, where, f"expected file = \"...\" or shape = "
                   f"{' | '.join(repr(s) for s in shapes)}")
    if "scale" in m:
        _num(path, f"{where}.scale", m["scale"], 0.0, lo_open=True)
    for k in ("rotate", "translate"):
        if k in m:
            _vec(path, f"{where}.{k}", m[k])
    if "size" in m:
        n = 3 if m.get("shape") == "cube" else 2
        _vec(path, f"{where}.size", m["size"], n, allow_scalar=True)
        if min(np.atleast_1d(m["size"])) <= 0:
            raise _err(path, f"{where}.size", f"expected positive numbers, got {m['size']!r}")
    for k in ("radius", "major_radius", "minor_radius"):
        if k in m:
            _num(path, f"{where}.{k}", m[k], 0.0, lo_open=True)
    for k, hi in (("divisions", 1024), ("subdivisions", 7)):
        if k in m:
            _num(path, f"{where}.{k}", m[k], 0 if k == "subdivisions" else 1, hi, integer=True)
    if "smooth" in m:
        _bool(path, f"{where}.smooth", m["smooth"])


def build_mesh(path, where, m, base_dir, shapes=OBJECT_SHAPES, settings=None):
    """The world-space trimesh of a mesh-like table: the shape or file, then scale, rotate,
    translate (the order [mesh] uses); files read under ``settings``."""
    try:
        if "shape" in m:
            shape = m["shape"]
            if shape == "cube":
                size = m.get("size", 1.0)
                mesh = _box(size if isinstance(size, list) else [size] * 3)
            else:
                args = {k: m[k] for k in ("size", "divisions", "radius", "subdivisions",
                                          "major_radius", "minor_radius") if k in m}
                if shape == "plane" and not isinstance(args.get("size", [0, 0]), list):
                    args["size"] = [args["size"]] * 2
                mesh = meshes.PROCEDURAL[shape](**args)
        else:
            f = m["file"]
            p = f if f in ("bunny", "@bunny") else _input(path, f"{where}.file", base_dir, f,
                                                          settings)
            mesh = meshes.load_mesh(p, resources.Limits(settings))
    except (meshes.MeshError, TypeError) as e:
        raise _err(path, f"{where}.file" if "file" in m else where, str(e)) from None
    s = float(m.get("scale", 1.0))
    R = euler_xyz_deg(np.asarray(m.get("rotate", (0, 0, 0)), float)[None])[0]
    v = (np.asarray(mesh.vertices) * s) @ R.T + np.asarray(m.get("translate", (0, 0, 0)), float)
    from .model.limits import MAX_COORD, SCALE_RANGE
    span, reach = float(np.ptp(v, axis=0).max()), float(np.abs(v).max())
    if not (span >= SCALE_RANGE[0] and reach <= MAX_COORD):
        raise _err(path, f"{where}.scale", f"the mesh spans {span:.3g} and reaches |x| = "
                   f"{reach:.3g}; expected at least {SCALE_RANGE[0]:g} across and within "
                   f"+-{MAX_COORD:g}")
    meta = dict(mesh.metadata)
    out = type(mesh)(v, mesh.faces, process=False)
    out.metadata.update(meta)
    return out


def _default_smooth(m):
    return bool(m.get("smooth", m.get("shape") not in ("plane", "cube")))


def parse_body(path, raw, scene):
    """[body] -> (visible or None for 'closed meshes only', Bsdf); needs [mesh]."""
    b = raw.get("body")
    if b is None:
        return None, None
    _keys(path, "body", b, BODY_KEYS)
    if raw.get("mesh") is None:
        raise _err(path, "body", "needs a [mesh] (explicit impulses have no surface to draw)")
    vis = _bool(path, "body.visible", b["visible"]) if "visible" in b else None
    return vis, (parse_bsdf(path, "body.bsdf", b["bsdf"]) if "bsdf" in b else None)


def parse_objects(path, raw, base_dir, settings=None):
    out = []
    objs = raw.get("object", [])
    if not isinstance(objs, list):
        raise _err(path, "object", "expected [[object]] tables")
    for i, o in enumerate(objs):
        where = f"object[{i}]"
        _keys(path, where, o, OBJECT_KEYS)
        check_mesh_table(path, where, o)
        name = o.get("name", f"object{i}")
        if not isinstance(name, str) or not name:
            raise _err(path, f"{where}.name", f"expected a non-empty string, got {name!r}")
        bsdf = parse_bsdf(path, f"{where}.bsdf", o.get("bsdf"))
        out.append(Surface(name, bsdf, _default_smooth(o),
                           loader=(lambda o=o, w=where: build_mesh(path, w, o, base_dir,
                                                                   settings=settings))))
    names = [s.name for s in out]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise _err(path, "object", f"names must be unique, {sorted(dup)[0]!r} repeats")
    return out


def parse_environment(path, raw, base_dir, settings=None):
    e = raw.get("environment")
    if e is None:
        return None
    _keys(path, "environment", e, ENVIRONMENT_KEYS)
    typ = e.get("type", "envmap" if "file" in e else "constant")
    if typ not in ("constant", "envmap"):
        raise _err(path, "environment.type", f"expected \"constant\" or \"envmap\", got {typ!r}")
    scale = _num(path, "environment.scale", e.get("scale", 1.0), 0.0)
    rot = _vec(path, "environment.rotate", e.get("rotate", [0, 0, 0]))
    if typ == "constant":
        if "file" in e:
            raise _err(path, "environment.file", "a constant environment takes radiance, not "
                       "a file (type = \"envmap\" reads one)")
        rad = _vec(path, "environment.radiance", e.get("radiance", [1, 1, 1]),
                   allow_scalar=True, lo=0.0)
        return Environment("constant", tuple(r * scale for r in rad), None, 1.0, rot)
    if "radiance" in e:
        raise _err(path, "environment.radiance", "an envmap takes file and scale, not radiance")
    f = e.get("file")
    if not isinstance(f, str):
        raise _err(path, "environment.file", "required for an envmap: a lat-long .exr")
    p = _input(path, "environment.file", base_dir, f, settings)
    if not f.lower().endswith(".exr"):
        raise _err(path, "environment.file", f"{f}: expected an OpenEXR (.exr) lat-long map")
    env = Environment("envmap", (1.0, 1.0, 1.0), p, scale, rot)
    try:                                 # header, then values: refused at load
        env.load(f"{path}: environment.file", settings)
    except ValueError as e:
        raise SceneError(str(e)) from None
    return env


def parse_lights(path, raw, base_dir, settings=None):
    out = []
    lights = raw.get("light", [])
    if not isinstance(lights, list):
        raise _err(path, "light", "expected [[light]] tables")
    for i, L in enumerate(lights):
        k = f"light[{i}]"
        _keys(path, k, L, ALL_LIGHT_KEYS)
        typ = L.get("type", "directional")
        if typ not in LIGHT_KEYS:
            raise _err(path, f"{k}.type", f"expected one of {', '.join(map(repr, LIGHT_KEYS))}"
                       f", got {typ!r}")
        for key in L:
            if key not in LIGHT_KEYS[typ]:
                raise _err(path, f"{k}.{key}", f"not a key of a {typ} light (keys: "
                           f"{', '.join(sorted(LIGHT_KEYS[typ] - {'type'}))})")
        if typ == "directional":
            d = _vec(path, f"{k}.direction", L.get("direction", [0, -1, 0]))
            if np.linalg.norm(d) == 0:
                raise _err(path, f"{k}.direction", "must not be zero")
            e = _vec(path, f"{k}.irradiance", L.get("irradiance", [1, 1, 1]), allow_scalar=True,
                     lo=0.0)
            out.append(Light("directional", d, irradiance=e))
        elif typ == "point":
            key = "irradiance" if "irradiance" in L else "intensity"
            p = _vec(path, f"{k}.position", L.get("position", [0, 0, 0]))
            e = _vec(path, f"{k}.{key}", L.get(key, [1, 1, 1]), allow_scalar=True, lo=0.0)
            out.append(Light("point", position=p, irradiance=e))
        elif typ == "spot":
            p = _vec(path, f"{k}.position", L.get("position", [0, 0, 0]))
            if "target" in L and "direction" in L:
                raise _err(path, k, "give target or direction, not both")
            if "target" in L:
                d = tuple(np.subtract(_vec(path, f"{k}.target", L["target"]), p))
                bad = f"{k}.target"
            else:
                d = _vec(path, f"{k}.direction", L.get("direction", [0, -1, 0]))
                bad = f"{k}.direction"
            if np.linalg.norm(d) == 0:
                raise _err(path, bad, "the spot must point somewhere (zero direction)")
            e = _vec(path, f"{k}.intensity", L.get("intensity", [1, 1, 1]), allow_scalar=True,
                     lo=0.0)
            cut = _num(path, f"{k}.cutoff_angle", L.get("cutoff_angle", 20.0), 0.0, 90.0,
                       lo_open=True)
            bw = _num(path, f"{k}.beam_width", L.get("beam_width", 0.75 * cut), 0.0, cut,
                      lo_open=True)
            d = np.asarray(d, float) / np.linalg.norm(d)
            out.append(Light("spot", tuple(float(x) for x in d), p, e, cut, bw))
        else:
            check_mesh_table(path, k, L, ("plane", "sphere", "cube"))
            rad = _vec(path, f"{k}.radiance", L.get("radiance", [1, 1, 1]), allow_scalar=True,
                       lo=0.0)
            surf = Surface(f"light{i}", None, _default_smooth(L),
                           loader=(lambda L=L, w=k: build_mesh(path, w, L, base_dir,
                                                               ("plane", "sphere", "cube"),
                                                               settings)))
            out.append(Light("area", radiance=rad, surface=surf))
    return out
