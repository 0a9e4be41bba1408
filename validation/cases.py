"""Cases of a suite: a scene seen from one view, at the suite's resolution.

Views are derived from the scene file's own camera (so a scene file needs one camera only):

- ``far``: the scene's camera as written.
- ``close``: the same line of sight, at ``CLOSE`` of the distance to the target (close-up).
- ``grazing``: the same distance and azimuth, lowered to ``GRAZING_DEG`` above the plane through
  the target perpendicular to the camera's up vector: grazing incidence on a ground plane
  (grass), silhouettes on closed shapes.
- an explicit table ``{origin, target, up, fov_y}`` in the suite file.

Suite files (``validation/suites/*.toml``) list scenes (a scene file relative to the suite file)
with their views and the methods and knob grids to sweep; see docs/VALIDATION.md.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mi_shellnoise.camera import Camera

CLOSE = 0.35
GRAZING_DEG = 4.0
SUITES = Path(__file__).parent / "suites"
SCENE_SETTINGS = ("warmup", "repeats", "max_repeats", "timing_rel_ci", "timing_budget_s")


@dataclass
class Case:
    scene: str
    view: str
    camera: Camera
    background: tuple
    build: object                      # () -> GaussianSet
    scene_file: str | None = None
    description: str = ""
    methods: list | None = None        # None: the suite's methods
    lit: bool = False                  # the whole shot (lights, environment, surfaces)
    drop: tuple = ()                   # lit variants: "environment", "lights", "surfaces"
    settings: dict = field(default_factory=dict)   # the scene's own timing settings (SCENE_SETTINGS)
    _scene: object = field(default=None, repr=False)
    _gs: object = field(default=None, repr=False)

    @property
    def name(self) -> str:
        return f"{self.scene}/{self.view}"

    def gaussians(self):
        if self._gs is None:
            self._gs = self.build()
        return self._gs

    def scene_obj(self):
        """A ``mi_shellnoise.scene.Scene`` with this case's camera (Mitsuba adapters need it)."""
        from mi_shellnoise import scene as scene_mod
        if self._scene is None:
            return scene_mod.Scene(camera=self.camera, background=tuple(self.background))
        c = self.camera
        sc = self._scene.with_camera(origin=tuple(c.origin), target=tuple(c.target),
                                     up=tuple(c.up), fov_y_deg=float(c.fov_y_deg),
                                     resolution=tuple(c.resolution))
        return drop_parts(sc, self.drop) if self.drop else sc

    def shot_key(self) -> str:
        """What a lit reference depends on beyond the Gaussians and the camera."""
        if not self.lit:
            return ""
        return f"lit:{self._scene.content_hash() if self._scene else ''}:{','.join(self.drop)}"


DROPS = ("environment", "lights", "surfaces")


def drop_parts(sc, drop):
    """A copy of scene ``sc`` without the named parts of its shot (lit variants that isolate
    one term of the lighting: the sun alone, the environment alone, the noise alone)."""
    import copy
    bad = set(drop) - set(DROPS)
    if bad:
        raise ValueError(f"drop: expected some of {', '.join(DROPS)}, got {sorted(bad)}")
    sc = copy.copy(sc)
    if "environment" in drop:
        sc.environment = None
    if "lights" in drop:
        sc.lights = []
    if "surfaces" in drop:
        sc.objects, sc._body_visible, sc._body = [], False, None
    return sc


def view_camera(base: Camera, view, resolution) -> Camera:
    """The camera of a named view (see module doc) or of an explicit view table."""
    res = tuple(int(v) for v in resolution) if resolution else tuple(base.resolution)
    o, t, up = (np.asarray(v, np.float64) for v in (base.origin, base.target, base.up))
    if isinstance(view, dict):
        cam = Camera(tuple(view.get("origin", base.origin)), tuple(view.get("target", base.target)),
                     tuple(view.get("up", base.up)), float(view.get("fov_y", base.fov_y_deg)), res)
        f = np.subtract(cam.target, cam.origin)
        if np.linalg.norm(f) == 0 or np.linalg.norm(np.cross(f, cam.up)) <= 1e-9 * \
                np.linalg.norm(f) * np.linalg.norm(cam.up):
            raise ValueError(f"view {view.get('name', view)!r}: origin equals target or up is "
                             "along the view direction (with the scene's camera filled in)")
        return cam
    if view == "far":
        return replace(base, resolution=res)
    if view == "close":
        return replace(base, origin=tuple(t + CLOSE * (o - t)), resolution=res)
    if view == "grazing":
        u = up / np.linalg.norm(up)
        v = o - t
        dist = np.linalg.norm(v)
        hor = v - (v @ u) * u
        hor = hor / np.linalg.norm(hor) if np.linalg.norm(hor) > 1e-9 * dist else \
            np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 0.0, 1.0])
        e = np.radians(GRAZING_DEG)
        return replace(base, origin=tuple(t + dist * (np.cos(e) * hor + np.sin(e) * u)),
                       resolution=res)
    raise ValueError(f"unknown view {view!r}: expected far, close, grazing or a table")


def scene_cases(path, views, resolution=None) -> list[Case]:
    """One case per view of a scene file (the Gaussians are generated once, shared)."""
    from mi_shellnoise import scene as scene_mod
    sc = scene_mod.load(str(path))
    name = sc.name or Path(path).stem
    desc = sc.raw.get("scene", {}).get("description", "")
    shared = {}

    def build():
        if "gs" not in shared:
            shared["gs"] = sc.noise().gaussians()
        return shared["gs"]

    out = []
    for v in views:
        vname = v.get("name", "view") if isinstance(v, dict) else v
        out.append(Case(name, vname, view_camera(sc.camera, v, resolution), tuple(sc.background),
                        build, str(path), desc, _scene=sc))
    return out


class SuiteError(ValueError):
    """A bad suite file: the message names the file, the key and what was expected."""


def load_suite(name_or_path) -> dict:
    """A suite definition: ``validation/suites/NAME.toml`` or a path, checked
    (``check_suite``)."""
    from mi_shellnoise import files
    p = Path(name_or_path)
    if not p.suffix:
        p = SUITES / f"{name_or_path}.toml"
    if not p.exists():
        have = ", ".join(sorted(q.stem for q in SUITES.glob("*.toml")))
        raise FileNotFoundError(f"no suite {name_or_path!r} (have: {have})")
    try:
        data = files.read_bytes(str(p), f"{p}: suite file", 16 << 20)
        suite = tomllib.loads(data.decode("utf-8"))
    except files.FileError as e:
        raise SuiteError(str(e)) from None
    except UnicodeDecodeError:
        raise SuiteError(f"{p}: not a suite: not UTF-8 text; expected TOML") from None
    except tomllib.TOMLDecodeError as e:
        raise SuiteError(f"{p}: not valid TOML: {e}") from None
    except RecursionError:
        raise SuiteError(f"{p}: not a usable suite: nested too deeply") from None
    check_suite(suite, str(p))
    suite["_path"] = str(p)
    return suite


VIEW_KEYS = {"name", "origin", "target", "up", "fov_y"}
SCENE_KEYS = {"name", "file", "views", "resolution", "methods", "lit", "drop", *SCENE_SETTINGS}
# [suite] keys and what each accepts: ("int"|"num", lo, hi) closed ("num>" : lo open), "str",
# "bool", "method" (a method's name), "targets" (a list of FLIP values in (0, 1])
SUITE_SETTINGS = {
    "name": "str", "description": "str", "resolution": "resolution",
    "warmup": ("int", 0, 1000),          # 0 (tests only): each point's first frame is timed
    "repeats": ("int", 1, 100000), "max_repeats": ("int", 1, 100000),
    "timing_rel_ci": ("num>", 0.0, 1.0), "timing_budget_s": ("num", 0.0, 1e6),
    "reference": "method", "fallback_reference": "method", "lit_reference": "method",
    "reference_spp": ("int", 2, 1 << 24), "reference_max_spp": ("int", 2, 1 << 30),
    "reference_budget_s": ("num", 0.0, 1e7), "noise_ratio": ("num>", 0.0, 1.0),
    "flip_targets": "targets", "hardcases": "bool", "oracle_check": "bool",
    "pixel_integration": ("int", 0, 16), "pixel_integration_budget_s": ("num", 0.0, 1e6)}


def _setting(path, key, spec, v, method_names=()):
    """One [suite] (or [[scene]]) setting checked against its ``SUITE_SETTINGS`` spec."""
    from mi_shellnoise.scene import SceneError, _num
    if spec == "str":
        ok, want = isinstance(v, str), "a string"
    elif spec == "bool":
        ok, want = isinstance(v, bool), "true or false"
    elif spec == "method":
        ok, want = v in method_names, "one of " + ", ".join(sorted(method_names))
    elif spec == "targets":
        ok = isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                         and 0 < x <= 1 for x in v)
        want = "a list of FLIP values in (0, 1]"
    elif spec == "resolution":
        return _resolution(path, key, v)
    else:
        kind, lo, hi = spec
        try:
            _num(path, key, v, lo, hi, lo_open=kind == "num>", integer=kind == "int")
        except SceneError as e:
            raise SuiteError(str(e)) from None
        return
    if not ok:
        raise SuiteError(f"{path}: {key}: expected {want}, got {v!r}")


def _resolution(path, key, r):
    if not (isinstance(r, list) and len(r) == 2 and all(
            isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 16384 for v in r)):
        raise SuiteError(f"{path}: {key}: expected [width, height] as integers in 1..16384, "
                         f"got {r!r}")


def check_suite(suite: dict, path: str) -> None:
    """The shape of a suite file: [[scene]] entries with a file, known views (a view table
    with a camera that can look: origin != target, up not along the view), resolutions."""
    from mi_shellnoise.scene import SceneError, _num, _vec
    from . import knobs, methods
    reg = methods.registry()
    for key in suite:
        if key not in ("suite", "methods", "scene"):
            raise SuiteError(f"{path}: {key}: unknown table; a suite has [suite], "
                             "[methods.NAME] and [[scene]]")
    cfg = suite.get("suite", {})
    if not isinstance(cfg, dict):
        raise SuiteError(f"{path}: suite: expected a [suite] table")
    for key, v in cfg.items():
        if key not in SUITE_SETTINGS:
            raise SuiteError(f"{path}: suite.{key}: unknown key; valid keys: "
                             f"{', '.join(sorted(SUITE_SETTINGS))}")
        _setting(path, f"suite.{key}", SUITE_SETTINGS[key], v, reg)
    _check_repeats(path, "suite", cfg)
    knobs.check_methods(path, "methods", suite.get("methods"), reg, SuiteError)
    scenes = suite.get("scene", [])
    if not isinstance(scenes, list) or not all(isinstance(s, dict) for s in scenes):
        raise SuiteError(f"{path}: scene: expected [[scene]] tables")
    for i, s in enumerate(scenes):
        k = f"scene[{i}]"
        for key in s:
            if key not in SCENE_KEYS:
                raise SuiteError(f"{path}: {k}.{key}: unknown key; valid keys: "
                                 f"{', '.join(sorted(SCENE_KEYS))}")
        if not isinstance(s.get("file"), str) or not s["file"]:
            raise SuiteError(f"{path}: {k}.file: required: the scene TOML, relative to the "
                             f"suite file (got {s.get('file')!r})")
        for key in SCENE_SETTINGS:
            if key in s:
                _setting(path, f"{k}.{key}", SUITE_SETTINGS[key], s[key])
        _check_repeats(path, k, {**cfg, **s})
        knobs.check_methods(path, f"{k}.methods", s.get("methods"), reg, SuiteError)
        for key in ("lit",):
            if key in s and not isinstance(s[key], bool):
                raise SuiteError(f"{path}: {k}.{key}: expected true or false, got {s[key]!r}")
        if "name" in s and not isinstance(s["name"], str):
            raise SuiteError(f"{path}: {k}.name: expected a string, got {s['name']!r}")
        if "resolution" in s:
            _resolution(path, f"{k}.resolution", s["resolution"])
        views = s.get("views", ["far"])
        if not isinstance(views, list) or not views:
            raise SuiteError(f"{path}: {k}.views: expected a list of \"far\", \"close\", "
                             "\"grazing\" or view tables")
        for j, v in enumerate(views):
            vk = f"{k}.views[{j}]"
            if isinstance(v, str):
                if v not in ("far", "close", "grazing"):
                    raise SuiteError(f"{path}: {vk}: expected far, close, grazing or a table, "
                                     f"got {v!r}")
                continue
            if not isinstance(v, dict):
                raise SuiteError(f"{path}: {vk}: expected a view name or table, got {v!r}")
            bad = set(v) - VIEW_KEYS
            if bad:
                raise SuiteError(f"{path}: {vk}.{sorted(bad)[0]}: unknown key; valid keys: "
                                 f"{', '.join(sorted(VIEW_KEYS))}")
            try:
                o = _vec(path, f"{vk}.origin", v["origin"]) if "origin" in v else None
                t = _vec(path, f"{vk}.target", v["target"]) if "target" in v else None
                up = _vec(path, f"{vk}.up", v["up"]) if "up" in v else None
                if "fov_y" in v:
                    _num(path, f"{vk}.fov_y", v["fov_y"], 0.0, 179.0, lo_open=True)
            except SceneError as e:
                raise SuiteError(str(e)) from None
            if o is not None and t is not None:
                f = np.subtract(t, o)
                if np.linalg.norm(f) == 0:
                    raise SuiteError(f"{path}: {vk}: origin equals target {list(o)}; expected a "
                                     "camera that looks somewhere")
                if up is not None and np.linalg.norm(np.cross(f, up)) <= 1e-9 * np.linalg.norm(
                        f) * np.linalg.norm(up):
                    raise SuiteError(f"{path}: {vk}.up: parallel to the view direction")


def _check_repeats(path, where, cfg):
    if "max_repeats" in cfg and cfg["max_repeats"] < cfg.get("repeats", 1):
        raise SuiteError(f"{path}: {where}.max_repeats: expected at least repeats "
                         f"({cfg.get('repeats')}), got {cfg['max_repeats']}")


def suite_cases(suite: dict) -> tuple[list[Case], list[dict]]:
    """(cases, problems): a scene that cannot be loaded is a problem, not an exception (its
    cases count as failed)."""
    from mi_shellnoise import files
    base = Path(suite["_path"]).parent
    res = suite.get("suite", {}).get("resolution")
    cases, problems = [], []
    for i, s in enumerate(suite.get("scene", [])):
        try:
            path = files.input_path(str(base), s["file"], f"{suite['_path']}: scene[{i}].file",
                                    what="suite")
            cs = scene_cases(path, s.get("views", ["far"]), s.get("resolution", res))
        except Exception as e:                       # missing file, SceneError, ...
            problems.append({"scene": s.get("name", str(s.get("file"))),
                             "error": f"{type(e).__name__}: {e}"})
            continue
        for c in cs:
            c.scene = s.get("name", c.scene)
            c.methods = s.get("methods")
            c.lit = bool(s.get("lit", False))
            c.drop = tuple(s.get("drop", ()))
            if c.drop and not c.lit:
                problems.append({"scene": c.scene, "error": "drop: only for lit = true"})
            c.settings = {k: s[k] for k in SCENE_SETTINGS if k in s}
        cases.extend(cs)
    return cases, problems
