"""Adapters: every renderer seen through one small interface, so the suite runs whatever exists.

A *method* renders a case (scene, view) with knob values and says what a frame cost:

    m = METHODS["oit"]; m.missing()            -> None, or why it cannot run here
    s = m.open(case)                           # upload / compile once per case
    img, ms = s.frame(**knobs)                 # float32 (H, W, 3) linear radiance, ms per frame
    s.close()

``family``: "realtime" (realtime.Renderer: frame time = wall clock around ``Renderer.render``;
``s.work(**knobs)``: the frame's counted work, ``Renderer.count_work``,
GPU work finished and the image read back; every knob of ``Renderer.render`` passes through,
``supersample`` = N among them (N x N sub-pixels per pixel, box-downsampled on the GPU: with
N = 8 the method's error is what is left when pixel integration is taken out), ``footprint``
and ``lowpass`` the pixel filter; adapter knobs: ``kernels`` = fraction of kernels
kept, see :func:`kernel_subset`), "reference" (Mitsuba emission-absorption: frame
time = one ``render(spp)`` call) or "oracle" (the float64 model, mi_shellnoise.model.oracle).
A *reference* adapter (refcache) has ``name``, ``version()`` and ``render(case, spp, seed)``.
A renderer whose module is missing is reported by ``missing()``, never an exception.
"""
from __future__ import annotations

import hashlib
import importlib
import time
from pathlib import Path

import numpy as np

SWEEP_SEED = 1 << 20          # reference-family sweep points use seeds the references never use
# lit cases' knobs (realtime/lighting.py) and the values a point that names none renders with
SHOT_DEFAULTS = {"shadow_layers": 16, "shadow_size": None, "shadows": True, "shadow_deep": True,
                 "env_shadows": 0, "multiple": True}
SHOT_KNOBS = tuple(SHOT_DEFAULTS)
ADAPTER_KNOBS = ("kernels",)           # the suite's own knob (kernel_subset), not a renderer's


def _missing(module: str):
    try:
        importlib.import_module(module)
        return None
    except Exception as e:                          # ImportError, or a broken module
        return f"{module}: {type(e).__name__}: {e}"


def _source_hash(*modules) -> str:
    h = hashlib.sha256()
    for mod in modules:
        m = importlib.import_module(mod)
        p = Path(m.__file__)
        files = sorted(p.parent.glob("*.py")) if p.name == "__init__.py" else [p]
        for f in files:
            h.update(f.read_bytes())
    return h.hexdigest()[:12]


# --------------------------------------------------------------------------- realtime

def kernel_subset(gs, keep: float, seed: int = 7):
    """The ``kernels`` knob: a fraction ``keep`` of the impulses (whole kernels, chosen by a
    fixed hash of the impulse index) with masses scaled by 1 / keep, so that the expected
    optical depth is unchanged (a stochastic level of detail: fewer kernels, more variance)."""
    if keep >= 1:
        return gs
    from mi_shellnoise.model import hashing
    imp = np.asarray(gs.impulse, np.int64)
    u = hashing.rand01(hashing.rand_u32(hashing.cell_key(imp, 0, 0, seed), 15))
    sub = gs.subset(np.nonzero(u < keep)[0])
    sub.mass = sub.mass / keep
    return sub


class _RealtimeSession:
    def __init__(self, method, case):
        self.method, self.case = method, case
        self.renderers = {}

    def renderer(self, keep: float, shot: tuple = ()):
        if keep not in self.renderers:
            from realtime.renderer import Renderer
            gs = kernel_subset(self.case.gaussians(), keep)
            self.renderers[keep] = Renderer(gs, self.case.camera, self.case.background)
        r = self.renderers[keep]
        if getattr(self.case, "lit", False) and getattr(r, "_shot_knobs", None) != shot:
            k = {**SHOT_DEFAULTS, **dict(shot)}   # lit case: the shot with this point's knobs
            r.set_shot(self.case.scene_obj(), layers=int(k["shadow_layers"]),
                       size=k["shadow_size"], shadows=bool(k["shadows"]),
                       deep=bool(k["shadow_deep"]), env_shadows=int(k["env_shadows"]),
                       multiple=bool(k["multiple"]))
            r._shot_knobs = shot
        return r

    def _split(self, knobs):
        knobs = dict(knobs)
        shot = tuple(sorted((k, knobs.pop(k)) for k in SHOT_KNOBS if k in knobs))
        return self.renderer(float(knobs.pop("kernels", 1.0)), shot), knobs

    def frame(self, **knobs):
        r, knobs = self._split(knobs)
        t = time.perf_counter()
        img = r.render(self.method, measured=False, **knobs)   # knobs not given: the code's
        ms = (time.perf_counter() - t) * 1e3
        return np.asarray(img[..., :3], np.float32), ms

    def work(self, **knobs) -> dict:
        """The counted work of one frame of this setting (``Renderer.count_work``)."""
        r, knobs = self._split(knobs)
        return r.count_work(self.method, measured=False, **knobs)

    def close(self):
        for r in self.renderers.values():
            r.release()                     # the GL context is process-wide: kept


class RealtimeMethod:
    family = "realtime"

    def __init__(self, name):
        self.name = name

    def missing(self):
        why = _missing("realtime.renderer")
        if why:
            return why
        from realtime import context, renderer
        if self.name not in renderer.METHODS:
            return f"realtime.renderer.METHODS has no {self.name!r}"
        why = _missing(f"realtime.{self.name}")
        if why:
            return why
        try:
            context.create()                # no OpenGL 4.3 here: missing, not a failure
        except Exception as e:
            return f"no OpenGL 4.3 context: {type(e).__name__}: {e}"
        return None

    def open(self, case):
        return _RealtimeSession(self.name, case)

    def options(self) -> set:
        """Knobs the method's renderer takes (``realtime.<name>.render``)."""
        from realtime import defaults
        return defaults.accepted(importlib.import_module(f"realtime.{self.name}").render)

    def default_knobs(self) -> dict:
        """The knobs it renders with when given none (the measured table)."""
        from realtime import defaults
        return {k: v for k, v in defaults.knobs(self.name).items() if k in self.options()}


# --------------------------------------------------------------------------- Mitsuba

class _MitsubaSession:
    def __init__(self, case, method):
        from mi_shellnoise.mitsuba.reference import Reference
        # unlit cases: the noise alone (no body, props or lights), what the realtime methods
        # draw unlit; lit cases: the whole shot, with the integrator the scene needs
        lit = getattr(case, "lit", False)
        self.r = Reference(case.scene_obj(), "auto" if lit else method, camera=case.camera,
                           gaussians=case.gaussians(), noise_only=not lit)
        self.k = 0

    def frame(self, spp=1):
        t = time.perf_counter()
        img = self.r.render(int(spp), SWEEP_SEED + self.k)
        self.k += 1                               # every frame an independent image
        return np.asarray(img, np.float32), (time.perf_counter() - t) * 1e3

    def close(self):
        pass


class MitsubaMethod:
    """Mitsuba's exact emission-absorption integrator (``ea``) or its ``volprim`` baseline."""

    family = "reference"

    def __init__(self, name="mitsuba_ea", integrator="ea"):
        self.name, self.integrator = name, integrator
        self._sessions = {}

    def missing(self):
        why = _missing("mi_shellnoise.mitsuba.reference")
        if why:
            return why
        try:
            import mi_shellnoise.mitsuba  # noqa: F401  (libLLVM for Dr.Jit before the variant is set)
            import mitsuba as mi
            if mi.variant() is None:
                mi.set_variant("llvm_ad_rgb")
        except Exception as e:
            return f"mitsuba llvm_ad_rgb: {type(e).__name__}: {e}"
        return None

    def open(self, case):
        return _MitsubaSession(case, self.integrator)

    # reference adapter (refcache)
    def version(self) -> str:
        from mi_shellnoise.mitsuba import reference
        return f"{reference.VERSION}-{self.integrator}-" + _source_hash(
            "mi_shellnoise.mitsuba.reference", "mi_shellnoise.mitsuba")

    def render(self, case, spp, seed):
        # one prepared scene at a time; the case is held so that its id cannot be reused
        held = self._sessions.get("case")
        if held is not case:
            self._sessions = {"case": case, "session": _MitsubaSession(case, self.integrator)}
        return self._sessions["session"].r.render(int(spp), int(seed))


# --------------------------------------------------------------------------- float64 oracle

def oracle_jittered(gs, camera, background, spp: int, seed: int) -> np.ndarray:
    """Box-filtered pixels by ``spp`` uniform random positions in each pixel (float64 oracle):
    an unbiased estimate of what a box-filtered reference converges to."""
    from mi_shellnoise.model import oracle
    rng = np.random.default_rng([seed, 0x5EED])
    H, W = camera.height, camera.width
    o = np.asarray(camera.origin, np.float64)
    out = np.zeros((H, W, 3))
    for j in range(H):
        for i in range(W):
            jit = rng.random((spp, 2))
            d = camera.ray_directions(i + jit[:, 0], j + jit[:, 1])
            for k in range(spp):
                out[j, i] += oracle.ray_radiance(gs, o, d[k], background=background)[0]
    return (out / spp).astype(np.float32)


class _OracleSession:
    def __init__(self, case):
        self.case = case

    def frame(self, spp_grid=1):
        from mi_shellnoise.model import oracle
        t = time.perf_counter()
        img = oracle.render(self.case.gaussians(), self.case.camera, self.case.background,
                            spp_grid=int(spp_grid))
        return img.astype(np.float32), (time.perf_counter() - t) * 1e3

    def close(self):
        pass


class OracleMethod:
    """The float64 oracle: as a method (``spp_grid``^2 box-filtered grid per pixel) and as the
    stand-in reference of small cases (jittered, so its halves are independent)."""

    family = "oracle"
    name = "oracle"

    def missing(self):
        return _missing("mi_shellnoise.model.oracle")

    def open(self, case):
        return _OracleSession(case)

    def version(self) -> str:
        return "oracle-jittered-1"

    def render(self, case, spp, seed):
        return oracle_jittered(case.gaussians(), case.camera, case.background, spp, seed)


def registry() -> dict:
    """All methods by name (available or not: ``missing()`` says)."""
    out = {n: RealtimeMethod(n) for n in ("instancing", "oit", "hybrid", "sorted", "raymarch")}
    out["mitsuba_ea"] = MitsubaMethod("mitsuba_ea", "ea")
    out["mitsuba_volprim"] = MitsubaMethod("mitsuba_volprim", "volprim")
    out["mitsuba_path"] = MitsubaMethod("mitsuba_path", "path")    # lit cases' reference
    out["oracle"] = OracleMethod()
    return out
