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
        return Camera(tuple(view.get("origin", base.origin)), tuple(view.get("target", base.target)),
                      tuple(view.get("up", base.up)), float(view.get("fov_y", base.fov_y_deg)), res)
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


def load_suite(name_or_path) -> dict:
    """A suite definition: ``validation/suites/NAME.toml`` or a path."""
    p = Path(name_or_path)
    if not p.suffix:
        p = SUITES / f"{name_or_path}.toml"
    if not p.is_file():
        have = ", ".join(sorted(q.stem for q in SUITES.glob("*.toml")))
        raise FileNotFoundError(f"no suite {name_or_path!r} (have: {have})")
    with open(p, "rb") as f:
        suite = tomllib.load(f)
    suite["_path"] = str(p)
    return suite


def suite_cases(suite: dict) -> tuple[list[Case], list[dict]]:
    """(cases, problems): a scene that cannot be loaded is a problem, not an exception."""
    base = Path(suite["_path"]).parent
    res = suite.get("suite", {}).get("resolution")
    cases, problems = [], []
    for s in suite.get("scene", []):
        path = (base / s["file"]).resolve()
        try:
            cs = scene_cases(path, s.get("views", ["far"]), s.get("resolution", res))
        except Exception as e:                       # missing file, SceneError, ...
            problems.append({"scene": s.get("name", str(path)), "error": f"{type(e).__name__}: {e}"})
            continue
        for c in cs:
            c.scene = s.get("name", c.scene)
            c.methods = s.get("methods")
            c.lit = bool(s.get("lit", False))
            c.drop = tuple(s.get("drop", ()))
            if c.drop and not c.lit:
                problems.append({"scene": c.scene, "error": "drop: only for lit = true"})
        cases.extend(cs)
    return cases, problems
