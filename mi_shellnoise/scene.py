"""Scene files: TOML that users write by hand, and the Python API of the same shape.

A scene is data and never runs code (``tomllib``; fields that are formulas use the parsed
grammar of ``model.expr``; arrays come from ``.npy``/``.npz`` with ``allow_pickle=False``).
Every error names the file, the key and what was expected, and suggests the nearest valid key
for a misspelt one. The format (docs/SCENES.md has a full example):

    [mesh]      file = "bunny.obj" | "bunny" (packaged asset) | shape = "plane"|"sphere"|"torus"
                with size/divisions | radius/subdivisions | major_radius/minor_radius;
                scale, rotate (Euler XYZ degrees), translate applied in that order
    [shell]     cell_size, impulses_per_cell, seed, height = [min, max], weight = [min, max],
                spin_jitter, bend_jitter (degrees), scale_jitter, truncation, profile,
                profile_tiles;  [[shell.kernel]] offset, rotation, scales, mass, colour
    [fields]    density, orientation, bend, spin, scale, colour  (model.fields)
    [[impulse]] explicit impulses instead of a mesh: position, rotation (degrees) or axes
                (3 column vectors), scale, weight, tint, kernel (a name in [kernels])
    [impulses]  file = "g.npz": explicit world Gaussians (means, covariances, masses, colours)
    [kernels]   named kernels for explicit impulses: [[kernels.NAME]] like [[shell.kernel]]
    [camera]    origin, target, up, fov_y, resolution = [width, height]
    [render]    background = [r, g, b], spp, max_depth, time
    [[light]]   type = "directional"|"point"|"spot"|"area" (``shot``)
    [material]  albedo = [r, g, b], phase = "isotropic" | {type = "hg", g} | {type = "fibre", ...}
                | "hair" | {type = "hair", eumelanin, pheomelanin (or melanin, redness),
                longitudinal_roughness, azimuthal_roughness, scale_tilt, eta} (model.fibre)
    [body], [[object]], [environment]: the rest of the shot (``shot``: body under the shell,
                props, environment light)
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import tomllib
from dataclasses import asdict, dataclass, field

import numpy as np

from . import checks, gaussian_file
from .checks import SceneError
from . import files
from . import progress
from . import resources
from . import settings as settings_mod
from .settings import Settings
from .camera import Camera
from .model import fibre
from .model import impulses as imp_mod
from .model import meshes, profile as profile_mod
from .model.fields import FieldError
from .model.gaussian import GaussianSet
from .model.kernel import Kernel, euler_xyz_deg
from .model.shell import CellSizeError, ShellNoise, build, parse_fields
from . import guests as guests_mod
from . import shot
from .shot import Light  # noqa: F401  (re-exported: scene.Light)

MODEL_VERSION = "2"    # bump when the model's definition changes (reference caches key on it)


# accepted ranges of numbers (model.limits: beyond them float32 renderers overflow)
from .model.limits import MAX_COORD, MAX_MASS, MAX_RADIANCE, MAX_WEIGHT, SCALE_RANGE  # noqa: E402
MAX_SCENE_BYTES = 64 << 20   # a scene file (TOML text)


# the schema: table -> allowed keys (a value of dict means a sub-table with its own keys)
SCHEMA = {
    "scene": {"name", "description"},
    "mesh": {"file", "shape", "size", "divisions", "radius", "subdivisions", "major_radius",
             "minor_radius", "height", "scale", "rotate", "translate"},
    "shell": {"cell_size", "impulses_per_cell", "seed", "height", "weight", "spin_jitter",
              "bend_jitter", "scale_jitter", "truncation", "profile", "profile_tiles", "kernel"},
    "fields": {"density", "orientation", "bend", "spin", "scale", "colour"},
    "camera": {"origin", "target", "up", "fov_y", "resolution"},
    "render": {"background", "spp", "max_depth", "time", "seed"},
    "material": {"albedo", "phase"},
    "impulses": {"file"},
    "kernels": None,      # free names
    "impulse": {"position", "rotation", "axes", "scale", "weight", "tint", "kernel"},
    "light": shot.ALL_LIGHT_KEYS,
    "body": shot.BODY_KEYS,
    "object": shot.OBJECT_KEYS,
    "environment": shot.ENVIRONMENT_KEYS,
    "noise": guests_mod.KEYS,
}
LIST_TABLES = ("impulse", "light", "object", "noise")      # [[name]] arrays of tables
GAUSSIAN_KEYS = {"offset", "rotation", "scales", "mass", "colour"}


@dataclass
class Material:
    albedo: tuple = (0.0, 0.0, 0.0)        # 0: emission-absorption only
    phase: object = "isotropic"


@dataclass
class Scene:
    """A loaded scene. ``noise()`` builds (and caches) the procedural noise definition."""

    path: str = "<memory>"
    mesh: dict | None = None
    shell: dict = field(default_factory=dict)
    fields: dict = field(default_factory=dict)
    kernels: dict = field(default_factory=dict)
    impulse_list: list = field(default_factory=list)
    impulse_file: str | None = None
    camera: Camera = field(default_factory=Camera)
    background: tuple = (0.0, 0.0, 0.0)
    render: dict = field(default_factory=dict)
    lights: list = field(default_factory=list)
    material: Material = field(default_factory=Material)
    objects: list = field(default_factory=list)       # shot.Surface of [[object]]
    guests: list = field(default_factory=list)        # guests.Guest of [[noise]]
    environment: "shot.Environment | None" = None
    name: str = ""
    _body_visible: bool | None = field(default=None, repr=False)   # None: closed meshes
    _body_bsdf: "shot.Bsdf | None" = field(default=None, repr=False)
    _body: object = field(default=None, repr=False)
    raw: dict = field(default_factory=dict, repr=False)
    _noise: ShellNoise | None = field(default=None, repr=False)
    _mesh_noted: bool = field(default=False, repr=False)
    _mesh_noted_layers: bool = field(default=False, repr=False)
    settings: Settings = field(default_factory=settings_mod.current, repr=False)

    @property
    def base_dir(self) -> str:
        return os.path.dirname(os.path.abspath(self.path)) if self.path != "<memory>" else "."

    @property
    def limits(self) -> "resources.Limits":
        """What this scene may read and spend (its settings' folders and memory budget), as
        the model and ``files`` take it."""
        return resources.Limits(self.settings)

    @property
    def explicit(self) -> bool:
        return self.mesh is None

    # ----------------------------------------------------------- the rest of the shot
    @property
    def body(self) -> "shot.Surface | None":
        """The shell's mesh as an opaque surface ([body]), None when not drawn: drawn by
        default when the mesh is closed (watertight), ``visible`` overrides; its BSDF
        defaults to a diffuse of the first kernel Gaussian's colour."""
        if self.mesh is None or self._body_visible is False:
            return None
        if self._body is None:
            m = self.load_mesh()
            if self._body_visible is None and not m.is_watertight:
                self._body_visible = False
                return None
            bsdf = self._body_bsdf
            if bsdf is None:
                c = np.clip(np.broadcast_to(np.asarray(self.shell["kernel"][0].get(
                    "colour", 1.0), float), (3,)), 0.0, 1.0)
                bsdf = shot.Bsdf("diffuse", tuple(float(v) for v in c))
            self._body = shot.Surface("body", bsdf, True, loader=lambda: m)
        return self._body

    def surfaces(self) -> list:
        """Every opaque surface a renderer draws: the body (if drawn), then [[object]]s, then
        the bodies of placed noises ([[noise]])."""
        bodies = [b for b in (g.body() for g in self.guests) if b is not None]
        return ([self.body] if self.body is not None else []) + list(self.objects) + bodies

    @property
    def has_emitters(self) -> bool:
        """Lights or an environment: the scene is lit (else emission-absorption)."""
        return bool(self.lights) or self.environment is not None

    def params(self) -> imp_mod.ShellParams:
        s = self.shell
        return imp_mod.ShellParams(
            cell_size=float(s.get("cell_size", 0.05)),
            impulses_per_cell=float(s.get("impulses_per_cell", 1.0)),
            seed=int(s.get("seed", 0)),
            height=tuple(float(v) for v in s.get("height", (0.0, 0.0))),
            weight=tuple(float(v) for v in s.get("weight", (1.0, 1.0))),
            spin_jitter=math.radians(float(s.get("spin_jitter", 180.0))),
            bend_jitter=math.radians(float(s.get("bend_jitter", 0.0))),
            scale_jitter=float(s.get("scale_jitter", 0.0)),
            profile_tiles=float(s.get("profile_tiles", 1.0)),
            truncation=float(s.get("truncation", 3.0)))

    def kernel(self, name: str | None = None) -> Kernel:
        spec = self.shell.get("kernel") if name is None else self.kernels.get(name)
        where = "shell.kernel" if name is None else f"kernels.{name}"
        if not spec:
            raise SceneError(f"{self.path}: {where}: no kernel given (expected [[{where}]] "
                             "tables with scales, mass, colour)")
        try:
            return Kernel.from_params(spec)
        except (ValueError, KeyError, TypeError) as e:
            raise SceneError(f"{self.path}: {where}: {e}") from None

    def profile(self) -> np.ndarray:
        """The distribution profile image of ``shell.profile`` (docs/MODEL.md s7)."""
        return profile_mod.make(self.shell.get("profile"), self.base_dir, self.limits)

    def check_fields(self):
        """Fields and profile parse (expressions, files, shapes) without the mesh: the checks
        that need no cells; SceneError naming the file."""
        try:
            parse_fields(self.fields, None, self.base_dir, self.limits)
            self.profile()
        except (FieldError, profile_mod.ProfileError) as e:
            raise SceneError(f"{self.path}: {e}") from None

    def load_mesh(self):
        m = self.mesh
        key = "mesh.file" if "file" in m else f"mesh (shape {m.get('shape')!r})"
        try:
            if "shape" in m:
                shape = m["shape"]
                if shape not in meshes.PROCEDURAL:
                    raise SceneError(f"{self.path}: mesh.shape: expected one of "
                                     f"{sorted(meshes.PROCEDURAL)}, got {shape!r}")
                args = {k: m[k] for k in ("size", "divisions", "radius", "subdivisions",
                                          "major_radius", "minor_radius", "height") if k in m}
                if "height" in args and shape != "terrain":
                    raise SceneError(f"{self.path}: mesh.height: only a shape = \"terrain\" "
                                     f"has a height (a formula of x and z), not a {shape}")
                try:                                   # before building it
                    resources.check_procedural(shape, args, self.path, self.settings)
                except resources.ResourceError as e:   # names the file and the key
                    raise SceneError(str(e)) from None
                mesh = meshes.PROCEDURAL[shape](**args)
            elif "file" in m:
                f = m["file"]
                path = f if f in ("bunny", "@bunny") else self.input_path(f, "mesh.file")
                mesh = meshes.load_mesh(path, self.limits)
            else:
                raise SceneError(f"{self.path}: mesh: expected file = \"...\" or shape = "
                                 "\"plane\"|\"sphere\"|\"torus\"")
        except (meshes.MeshError, TypeError, ValueError) as e:
            if isinstance(e, SceneError):
                raise
            raise SceneError(f"{self.path}: {key}: {e}") from None
        s = float(m.get("scale", 1.0))
        R = euler_xyz_deg(np.asarray(m.get("rotate", (0, 0, 0)), float)[None])[0]
        v = (np.asarray(mesh.vertices) * s) @ R.T + np.asarray(m.get("translate", (0, 0, 0)), float)
        reach = float(np.abs(v).max())
        if not reach <= MAX_COORD:
            raise SceneError(f"{self.path}: mesh.scale, mesh.translate: the mesh reaches "
                             f"|x| = {reach:.3g}; expected vertices within +-{MAX_COORD:g}")
        span = float(np.ptp(v, axis=0).max())
        if not span >= SCALE_RANGE[0]:
            raise SceneError(f"{self.path}: mesh.scale: the mesh spans {span:.3g}; expected "
                             f"at least {SCALE_RANGE[0]:g} across (the model's smallest length)")
        meta = dict(mesh.metadata)
        mesh = type(mesh)(v, mesh.faces, process=False)
        mesh.metadata.update(meta)
        # what a mesh file means for the shell, once per scene (procedural shapes are known:
        # a plane is open by design)
        if not self._mesh_noted and "shape" not in m:
            self._mesh_noted = True
            for line in meshes.report(mesh):
                print(f"note: {self.path}: mesh: {line}", file=sys.stderr)
        return mesh

    def input_path(self, name: str, key: str) -> str:
        """The checked real path of a file this scene names at ``key`` (``files.input_path``:
        under the scene's folder, the packaged assets or an ``--allow-path`` folder)."""
        try:
            return files.input_path(self.base_dir, name, f"{self.path}: {key}",
                                    limits=self.limits)
        except files.FileError as e:
            raise SceneError(str(e)) from None

    def input_files(self, missing_ok: bool = True) -> list[str]:
        """Real paths of every file the scene reads (itself included), each checked by
        ``input_path`` (inside the sandbox, a regular file): what an output must never
        overwrite. A file that does not exist yet is left out (``missing_ok``; reading it
        fails later, naming its key)."""
        out = [os.path.realpath(self.path)] if self.path != "<memory>" else []
        for key, f in _file_keys(self.raw):
            if f in ("bunny", "@bunny") and key.endswith("file"):
                continue
            try:
                out.append(self.input_path(f, key))
            except SceneError:
                if not (missing_ok and isinstance(f, str) and not os.path.lexists(
                        os.path.join(self.base_dir, f))):
                    raise
        for g in self.guests:
            out += g.scene.input_files(missing_ok)
        return out
    def check_resources(self, mesh, params, n_gaussians: int, stage: str = "cells"):
        """Refuse (ResourceError, one line) a shell whose ``stage`` cannot fit the budget."""
        est = resources.estimate(mesh, params, n_gaussians)
        m = self.mesh or {}
        tr = np.abs(np.asarray(m.get("translate", (0, 0, 0)), float)).max()
        resources.check(est, stage, scaled=float(m.get("scale", 1.0)) != 1.0,
                        translated=bool(tr > 0.5 * est["extent"]), where=self.path,
                        settings=self.settings)
        return est

    def noise(self, time: float | None = None) -> ShellNoise:
        """The procedural definition (cells + baked fields), or the explicit Gaussians."""
        if self._noise is not None and time is None:
            return self._noise
        mesh = None if self.explicit else self.load_mesh()     # errors name mesh.* keys
        try:
            if self.explicit:
                gs = self.explicit_gaussians()
                sn = ShellNoise(self.params(), self.kernel() if self.shell.get("kernel") else
                                _unit_kernel(), np.ones((1, 1), np.float32), explicit=gs)
            else:
                self._check_cell_index(mesh)
                prof = self.profile()
                t = self.render.get("time") if time is None else time
                params, kern = self.params(), self.kernel()
                self.check_resources(mesh, params, len(kern))    # before the cells exist
                sn = build(mesh, params, kern, self.fields, prof, self.base_dir, t,
                           limits=self.limits, progress=progress.bar)
                sn.source = self.path
        except (FieldError, CellSizeError, profile_mod.ProfileError) as e:
            raise SceneError(f"{self.path}: {e}") from None
        except resources.ResourceError as e:        # names the file and the key already
            raise SceneError(str(e)) from None
        except ValueError as e:
            if isinstance(e, SceneError):
                raise
            raise SceneError(f"{self.path}: shell: {e}") from None
        if getattr(sn.cells, "dropped", 0) and not self._mesh_noted_layers:
            self._mesh_noted_layers = True
            print(f"note: {self.path}: mesh: {sn.cells.dropped} surface layers beyond the "
                  "4 nearest of their cell are not stored (they get no impulses there)",
                  file=sys.stderr)
        if time is None:
            self._noise = sn
        return sn

    def _check_cell_index(self, mesh):
        """Cell indices (x / h) must fit int32 in every port."""
        h = self.params().cell_size
        hmax = max((abs(float(v)) for v in self.shell.get("height", (0.0, 0.0))), default=0.0)
        reach = float(np.abs(np.asarray(mesh.vertices)).max()) + hmax + 2 * h
        if reach / h >= 2.0 ** 30:
            raise SceneError(f"{self.path}: shell.cell_size: h = {h:g} with the mesh reaching "
                             f"|x| = {reach:.3g} gives cell indices beyond 2^30 (int32 in the "
                             f"renderers); expected h >= {reach / 2.0 ** 30:.3g}")

    def explicit_gaussians(self) -> GaussianSet:
        """World Gaussians of [[impulse]] entries (through the model's ``to_gaussians``) and of
        an [impulses] file."""
        sets = []
        # the scene's truncation; else the file's; else the default
        given = float(self.shell["truncation"]) if "truncation" in self.shell else None
        from_file = None if not self.impulse_file else load_gaussians_npz(
            self.input_path(self.impulse_file, "impulses.file"), given, self.path, self.settings)
        trunc = given if given is not None else (from_file.truncation if from_file else
                                                 self.params().truncation)
        kernels = {}                      # each named kernel is built once
        for i, e in enumerate(self.impulse_list):
            key = f"impulse[{i}]"
            # the named kernel; else [[shell.kernel]]; else the only one of [kernels]
            name = e.get("kernel")
            if name is None and not self.shell.get("kernel"):
                if len(self.kernels) != 1:
                    raise SceneError(f"{self.path}: {key}.kernel: required (a name in "
                                     f"[kernels]: {', '.join(self.kernels) or 'none'}) when "
                                     "there is no [[shell.kernel]]")
                name = next(iter(self.kernels))
            if name not in kernels:
                kernels[name] = self.kernel(name)
            kern = kernels[name]
            if "position" not in e:
                raise SceneError(f"{self.path}: {key}.position: required")
            try:
                imp = imp_mod.explicit(e["position"], e.get("scale", 1.0), e.get("weight", 1.0),
                                       e.get("tint", 1.0), e.get("rotation", (0, 0, 0)),
                                       e.get("axes"), candidate=i)
            except ValueError as err:          # "name: what was expected"
                raise SceneError(f"{self.path}: {key}.{err}") from None
            except TypeError as err:
                raise SceneError(f"{self.path}: {key}: {err}") from None
            fault = imp_mod.derived_fault(kern, imp.scale, abs(float(imp.weight[0])), imp.tint)
            if fault is not None:
                _, name, msg = fault
                raise SceneError(f"{self.path}: {key}.{name}: "
                                 f"{getattr(imp, name)[0].tolist()} {msg}")
            sets.append(imp_mod.to_gaussians(imp, kern, trunc))
        if from_file is not None:
            sets.append(from_file)
        if not sets:
            raise SceneError(f"{self.path}: no mesh and no impulses: expected a [mesh] table, "
                             "[[impulse]] entries or [impulses] file = \"....npz\"")
        gs = GaussianSet.concat(sets)
        return gs

    def content_hash(self) -> str:
        """Hash of everything that defines the picture (scene data, referenced files, model
        version): reference caches and EXR headers key on it."""
        h = hashlib.sha256()
        h.update(MODEL_VERSION.encode())
        h.update(json.dumps(self.raw, sort_keys=True, default=str).encode())
        for g in self.guests:
            h.update(g.scene.content_hash().encode())
        for key, f in _file_keys(self.raw):
            try:                 # only what the sandbox lets the scene read, never a FIFO
                p = files.input_path(self.base_dir, f, key, limits=self.limits)
            except files.FileError:
                continue
            with files.open_input(p, key) as fh:
                d = hashlib.sha256()
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    d.update(chunk)
                h.update(d.digest())
        return h.hexdigest()[:16]

    def with_camera(self, **kw) -> "Scene":
        """A copy with camera fields replaced (e.g. other views of the same noise)."""
        import copy
        s = copy.copy(self)
        s.camera = Camera(**{**asdict(self.camera), **kw})
        s.raw = json.loads(json.dumps(self.raw, default=list))
        s.raw.setdefault("camera", {}).update({("fov_y" if k == "fov_y_deg" else k): list(v)
                                               if isinstance(v, tuple) else v for k, v in kw.items()})
        return s


    def with_time(self, t: float) -> "Scene":
        """A copy at scene time ``t`` (``render.time``: the ``t`` of formulas and of the wind
        field); its ``noise()`` and ``content_hash()`` are those of that time."""
        import copy
        t = float(t)
        if not math.isfinite(t):
            raise SceneError(f"{self.path}: render.time: expected a finite number, got {t}")
        s = copy.copy(self)
        s.render = dict(self.render, time=t)
        s.raw = json.loads(json.dumps(self.raw, default=list))
        s.raw.setdefault("render", {})["time"] = t
        s._noise = None
        return s


def _unit_kernel() -> Kernel:
    return Kernel.from_params([{"scales": (1, 1, 1)}])


def _file_keys(raw, where=""):
    """(key, name) of every ``file = "..."`` of a scene's tables, in file order."""
    out = []
    if isinstance(raw, dict):
        for k, v in raw.items():
            key = f"{where}.{k}" if where else str(k)
            if k == "file" and isinstance(v, str):
                out.append((key, v))
            else:
                out += _file_keys(v, key)
    elif isinstance(raw, list):
        for i, v in enumerate(raw):
            out += _file_keys(v, f"{where}[{i}]")
    return out


def load_gaussians_npz(path: str, truncation: float | None = None,
                       scene_path: str = "", settings=None) -> GaussianSet:
    """World Gaussians of an .npz (``gaussian_file``, the format ``shellnoise impulses``
    writes), errors as ``SceneError`` naming the scene's key."""
    where = f"{scene_path}: impulses.file: {path}" if scene_path else path
    try:
        return gaussian_file.read(path, truncation, where, settings)
    except gaussian_file.GaussianFileError as e:
        raise SceneError(str(e)) from None


# --------------------------------------------------------------------------- parsing

def load(path: str, settings: Settings | None = None) -> Scene:
    """Read and validate a scene file (a regular file of UTF-8 TOML text); every file it
    names is checked to exist inside the sandbox (``files.input_path``) of ``settings``
    (default: the current settings), which the scene keeps for everything it reads later."""
    path = os.fspath(path)
    if not os.path.lexists(path):
        raise SceneError(f"{path}: scene file not found")
    try:
        data = files.read_bytes(path, f"{path}: scene file", MAX_SCENE_BYTES)
    except files.FileError as e:
        raise SceneError(str(e)) from None
    if data.startswith((b"\xff\xfe", b"\xfe\xff")) or b"\0" in data[:4096]:
        raise SceneError(f"{path}: not a scene: binary or UTF-16 data; expected TOML text in "
                         "UTF-8")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneError(f"{path}: not a scene: byte {data[e.start]:#04x} at offset "
                         f"{e.start} is not UTF-8; expected TOML text in UTF-8") from None
    sc = loads(text, path, settings)
    sc.input_files()
    return sc


def loads(text: str, path: str = "<memory>", settings: Settings | None = None) -> Scene:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{path}: not valid TOML: {e}") from None
    except RecursionError:
        raise SceneError(f"{path}: not a usable scene: arrays or tables nested too deeply "
                         "for the TOML reader") from None
    return from_dict(raw, path, settings)


# the checks every section of the format uses (``checks``), under their names here
_suggest, _check_keys, _vec, _num, _show = (checks.suggest, checks.check_keys,
                                            checks.require_vector, checks.require_number,
                                            checks.show)
require_number, require_vector = checks.require_number, checks.require_vector



MESH_ARGS = {   # procedural shapes: key -> (kind, lo, hi); integer bounds keep indices int32
    "size": ("vec2", 0.0, MAX_COORD), "divisions": ("int", 1, 46340),
    "radius": ("num", 0.0, MAX_COORD), "subdivisions": ("int", 0, 14),
    "major_radius": ("num", 0.0, MAX_COORD), "minor_radius": ("num", 0.0, MAX_COORD),
}


def _check_mesh(path, m):
    """[mesh]: a file name or a known shape with numeric arguments, scale / rotate /
    translate in range (errors name mesh.* keys)."""
    if "file" in m and not isinstance(m["file"], str):
        raise SceneError(f"{path}: mesh.file: expected a file name, got {_show(m['file'])}")
    if "shape" in m and m["shape"] not in meshes.PROCEDURAL:
        raise SceneError(f"{path}: mesh.shape: expected one of {sorted(meshes.PROCEDURAL)}, "
                         f"got {_show(m['shape'])}")
    for k, (kind, lo, hi) in MESH_ARGS.items():
        if k not in m:
            continue
        if kind == "vec2":
            _vec(path, f"mesh.{k}", m[k], 2, positive=True, hi=hi)
        else:
            _num(path, f"mesh.{k}", m[k], lo, hi, lo_open=kind == "num", integer=kind == "int")
    if "scale" in m:
        _num(path, "mesh.scale", m["scale"], 0.0, MAX_COORD, lo_open=True)
    if "rotate" in m:
        _vec(path, "mesh.rotate", m["rotate"], lo=-MAX_COORD, hi=MAX_COORD)
    if "translate" in m:
        _vec(path, "mesh.translate", m["translate"], lo=-MAX_COORD, hi=MAX_COORD)


def _check_gaussians(path, where, gl):
    if not isinstance(gl, list) or not gl:
        raise SceneError(f"{path}: {where}: expected [[{where}]] tables (1 to 8 Gaussians)")
    for i, g in enumerate(gl):
        k = f"{where}[{i}]"
        _check_keys(path, k, g, GAUSSIAN_KEYS)
        if "scales" not in g:
            raise SceneError(f"{path}: {k}.scales: required (3 numbers >= 0, at most one 0)")
        sc = _vec(path, f"{k}.scales", g["scales"])
        if not all(s == 0 or SCALE_RANGE[0] <= s <= SCALE_RANGE[1] for s in sc):
            raise SceneError(f"{path}: {k}.scales: expected 0 or numbers in "
                             f"[{SCALE_RANGE[0]:g}, {SCALE_RANGE[1]:g}], got {list(sc)}")
        if sum(s == 0 for s in sc) > 1:
            raise SceneError(f"{path}: {k}.scales: at most one scale may be 0 (a sheet), got "
                             f"{list(sc)}")
        for name in ("offset", "rotation"):
            if name in g:
                _vec(path, f"{k}.{name}", g[name], lo=-MAX_COORD, hi=MAX_COORD)
        if "colour" in g:
            _vec(path, f"{k}.colour", g["colour"], allow_scalar=True, lo=0.0, hi=MAX_RADIANCE)
        if "mass" in g:
            _num(path, f"{k}.mass", g["mass"], 0.0, MAX_MASS)


def from_dict(raw: dict, path: str = "<memory>", settings: Settings | None = None) -> Scene:
    """Validate a parsed scene (the TOML's tables) and build a ``Scene`` that reads its files
    under ``settings`` (default: the current settings)."""
    _check_keys(path, "", raw, SCHEMA)
    for t, allowed in SCHEMA.items():
        if t in raw and allowed is not None:
            items = raw[t] if t in LIST_TABLES else [raw[t]]
            if t in LIST_TABLES and not isinstance(raw[t], list):
                raise SceneError(f"{path}: {t}: expected [[{t}]] tables")
            for i, item in enumerate(items):
                _check_keys(path, t if len(items) == 1 and t not in LIST_TABLES
                            else f"{t}[{i}]", item, allowed)
    sc = Scene(path=path, raw=raw, settings=settings or settings_mod.current())
    sc.name = raw.get("scene", {}).get("name", os.path.splitext(os.path.basename(path))[0])
    sc.mesh = raw.get("mesh")
    if sc.mesh is not None:
        _check_mesh(path, sc.mesh)
    sh = dict(raw.get("shell", {}))
    sc.shell = sh
    if "cell_size" in sh:
        _num(path, "shell.cell_size", sh["cell_size"], 0.0, MAX_COORD, lo_open=True)
    if "impulses_per_cell" in sh:
        _num(path, "shell.impulses_per_cell", sh["impulses_per_cell"], 0.0, imp_mod.MAX_LAMBDA)
    if "seed" in sh:
        _num(path, "shell.seed", sh["seed"], 0, 2 ** 32 - 1, integer=True)
    for k, lim in (("height", MAX_COORD), ("weight", MAX_WEIGHT)):
        if k in sh:
            a = _vec(path, f"shell.{k}", sh[k], 2, lo=-lim, hi=lim)
            if a[1] < a[0]:
                raise SceneError(f"{path}: shell.{k}: expected [min, max] with min <= max")
    for k in ("spin_jitter", "bend_jitter"):
        if k in sh:
            _num(path, f"shell.{k}", sh[k], 0.0, 360.0)
    if "scale_jitter" in sh:
        _num(path, "shell.scale_jitter", sh["scale_jitter"], 0.0, 0.99)
    if "truncation" in sh:
        _num(path, "shell.truncation", sh["truncation"], 1.0, 6.0)
    if "profile_tiles" in sh:
        _num(path, "shell.profile_tiles", sh["profile_tiles"], 0.0, 64.0, lo_open=True)
    if "kernel" in sh:
        _check_gaussians(path, "shell.kernel", sh["kernel"])
    kernels = raw.get("kernels", {})
    if not isinstance(kernels, dict):
        raise SceneError(f"{path}: kernels: expected [[kernels.NAME]] tables")
    for name, gl in kernels.items():
        _check_gaussians(path, f"kernels.{name}", gl)
    sc.kernels = kernels
    sc.fields = dict(raw.get("fields", {}))
    sc.impulse_list = list(raw.get("impulse", []))
    for i, e in enumerate(sc.impulse_list):
        if "kernel" in e and not isinstance(e["kernel"], str):
            raise SceneError(f"{path}: impulse[{i}].kernel: expected a kernel name (a string "
                             f"naming [[kernels.NAME]]), got {_show(e['kernel'])}")
        if "kernel" in e and e["kernel"] not in kernels:
            raise SceneError(f"{path}: impulse[{i}].kernel: unknown kernel {e['kernel']!r}"
                             f"{_suggest(e['kernel'], kernels) if kernels else '; no [kernels]'}")
    sc.impulse_file = raw.get("impulses", {}).get("file")
    if sc.impulse_file is not None and not isinstance(sc.impulse_file, str):
        raise SceneError(f"{path}: impulses.file: expected a file name, got "
                         f"{_show(sc.impulse_file)}")
    if sc.mesh is None and not sc.impulse_list and not sc.impulse_file:
        raise SceneError(f"{path}: expected a [mesh] table, [[impulse]] entries or "
                         "[impulses] file = \"....npz\"")
    if sc.mesh is not None and "kernel" not in sh:
        raise SceneError(f"{path}: shell.kernel: a mesh scene needs [[shell.kernel]] tables")
    cam = raw.get("camera", {})
    res = cam.get("resolution", [256, 256])
    if (not isinstance(res, list) or len(res) != 2 or not all(isinstance(r, int) and
                                                              not isinstance(r, bool) and
                                                              0 < r <= 16384 for r in res)):
        raise SceneError(f"{path}: camera.resolution: expected [width, height] as integers in "
                         f"1..16384, got {res!r}")
    origin = _vec(path, "camera.origin", cam.get("origin", [0, 0, 5]), lo=-MAX_COORD, hi=MAX_COORD)
    target = _vec(path, "camera.target", cam.get("target", [0, 0, 0]), lo=-MAX_COORD, hi=MAX_COORD)
    up = _vec(path, "camera.up", cam.get("up", [0, 1, 0]), lo=-MAX_COORD, hi=MAX_COORD)
    fov = _num(path, "camera.fov_y", cam.get("fov_y", 40.0), 0.0, 179.0, lo_open=True)
    f = np.subtract(target, origin)
    if np.linalg.norm(f) == 0 or np.linalg.norm(np.cross(f, up)) <= 1e-9 * np.linalg.norm(f) * \
            np.linalg.norm(up):
        raise SceneError(f"{path}: camera: target must differ from origin and up must not be "
                         "parallel to the view direction")
    sc.camera = Camera(origin, target, up, float(fov), tuple(res))
    rd = dict(raw.get("render", {}))
    sc.render = rd
    bg = _vec(path, "render.background", rd.get("background", [0, 0, 0]), allow_scalar=True,
              lo=0.0, hi=MAX_RADIANCE)
    sc.background = bg
    for k, lo in (("spp", 1), ("max_depth", 1)):
        if k in rd:
            _num(path, f"render.{k}", rd[k], lo, 1 << 24, integer=True)
    if "time" in rd:
        _num(path, "render.time", rd["time"], -MAX_COORD, MAX_COORD)
    _parse_shot(raw, path, sc)
    mat = raw.get("material", {})
    alb = _vec(path, "material.albedo", mat.get("albedo", [0, 0, 0]), allow_scalar=True)
    if min(alb) < 0 or max(alb) > 1:
        raise SceneError(f"{path}: material.albedo: expected numbers in [0, 1], got {list(alb)}")
    phase = mat.get("phase", "isotropic")
    if not (phase in ("isotropic", "fibre", "hair") or (isinstance(phase, dict) and phase.get(
            "type") in ("isotropic", "hg", "fibre", "hair"))):
        raise SceneError(f"{path}: material.phase: expected \"isotropic\", \"fibre\", "
                         f"\"hair\", {{type = \"hg\", g = ...}}, {{type = \"fibre\", ...}} or "
                         f"{{type = \"hair\", eumelanin = ..., ...}}, got {phase!r}")
    if isinstance(phase, dict) and phase.get("type") == "hg":
        _num(path, "material.phase.g", phase.get("g", 0.0), -0.99, 0.99)
    if isinstance(phase, dict) and phase.get("type") == "hair":
        _check_keys(path, "material.phase", phase, ("type",) + fibre.KEYS + fibre.MELANIN_KEYS)
        try:         # fibre lobes (model.fibre): the message starts with the key
            fibre.HairParams.from_dict({k: v for k, v in phase.items() if k != "type"})
        except ValueError as e:
            raise SceneError(f"{path}: material.phase.{e}") from None
    sc.material = Material(alb, phase)
    sc.guests = _parse_guests(raw, path, sc)
    return sc


_GUEST_DEPTH = 0     # > 0 while a [[noise]] guest loads (guests of guests are refused)


def _parse_guests(raw, path, sc) -> list:
    """[[noise]]: other scenes' shells placed in this one (module ``guests``)."""
    global _GUEST_DEPTH
    out = []
    if raw.get("noise") and _GUEST_DEPTH:
        raise SceneError(f"{path}: noise: a placed scene places noises of its own ([[noise]]);"
                         " guests cannot be nested")
    for i, entry in enumerate(raw.get("noise", [])):
        where = f"noise[{i}]"
        name = guests_mod.scene_name(path, where, entry)
        scale, M = guests_mod.placement(path, where, entry)
        packaged = example_scene(name)
        if os.sep not in name and "/" not in name and not name.endswith(".toml") and \
                os.path.isfile(packaged):
            file = packaged
        else:
            file = sc.input_path(name, f"{where}.scene")
        _GUEST_DEPTH += 1
        try:
            g = load(file, sc.settings)
        finally:
            _GUEST_DEPTH -= 1
        guests_mod.check_guest(path, where, g)
        out.append(guests_mod.Guest(g, scale, M, where))
    return out


def _parse_shot(raw, path, sc):
    """[[light]], [body], [[object]], [environment] (module ``shot``)."""
    sc.lights = shot.parse_lights(path, raw, sc.base_dir, sc.settings)
    sc._body_visible, sc._body_bsdf = shot.parse_body(path, raw, sc)
    sc.objects = shot.parse_objects(path, raw, sc.base_dir, sc.settings)
    sc.environment = shot.parse_environment(path, raw, sc.base_dir, sc.settings)
    if sc.environment is not None and "background" in raw.get("render", {}):
        raise SceneError(f"{path}: render.background: not with an [environment] (escaping "
                         "rays see the environment; remove one of them)")


def example_scene(name: str) -> str:
    """Path of a shipped example scene (``mi_shellnoise/scenes/NAME.toml``, package data; in a
    checkout also ``validation/scenes/NAME.toml``, a link to that folder)."""
    from importlib import resources
    return str(resources.files("mi_shellnoise") / "scenes" / f"{name}.toml")


def default_scene() -> Scene:
    """The embedded default scene that ``shellnoise demo`` runs: the fur bunny (paper Fig. 7)."""
    return load(example_scene("fur_bunny"))
