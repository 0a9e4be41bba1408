"""The scene's noise and realtime renderer kept in step with the document, doing the least work.

After an edit, ``Live.sync`` compares the new scene with the one on the GPU and redoes only
what the edit touched (the realtime ``Renderer``'s public API):

    mesh, cell size, shell height, truncation   new cells (``scene.noise``) -> ``set_noise``
    seed, impulses per cell, jitters, weights,  same cells, new ``ShellParams`` / profile
    profile                                     -> ``update_fields`` (cells + params re-uploaded)
    fields (painted ones included)              fields re-baked at the cells -> ``update_fields``
    kernel                                      ``update_kernel`` (impulses kept, re-expanded)
    background                                  the renderer's background
    explicit scenes                             the Gaussians re-uploaded (``set_gaussians``)

A failing rebuild (a field that evaluates to NaN somewhere, a painted scale that makes the
kernel overflow its cell) keeps the last good frame and reports ``error``. Works with any
moderngl context: the window's, or the headless EGL one (tests, benchmarks).
"""
from __future__ import annotations

import time

import numpy as np

from .. import scene as scene_mod
from ..model import profile as profile_mod
from ..model.fields import FieldError
from ..model.shell import CellSizeError, build, check_cell_size

# shell keys whose change rebuilds the cells; every other one (the schema's, less the kernel,
# which has its own path) regenerates the impulses only
CELL_KEYS = ("cell_size", "height", "truncation")
PARAM_KEYS = tuple(sorted(scene_mod.SCHEMA["shell"] - {"kernel"} - set(CELL_KEYS)))


def _eq(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape \
            and np.array_equal(a, b)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_eq(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_eq(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


class Live:
    def __init__(self, doc, camera, ctx=None):
        self.doc, self.ctx = doc, ctx
        self.camera = camera
        self.renderer = None
        self.noise = None
        self.scene = None
        self.error = ""
        self.time = None            # wind time (None: the scene's render.time)
        self.last_update = ""
        self.update_ms = 0.0
        self._version = -1
        self.sync()

    @property
    def kernels(self) -> int:
        return 0 if self.renderer is None else self.renderer.n_kernels

    def _renderer(self, source, background):
        from realtime import Renderer
        if self.renderer is None:
            self.renderer = Renderer(source, self.camera, background, ctx=self.ctx)
        elif hasattr(source, "ijk"):
            self.renderer.set_noise(source)
        else:
            self.renderer.set_gaussians(source)

    def sync(self, force: bool = False) -> bool:
        """Bring noise and GPU up to the document; returns whether anything was redone."""
        if self.doc.version == self._version and not force:
            return False
        t0 = time.perf_counter()
        try:
            new = scene_mod.from_dict(self.doc.raw(), self.doc.path)
            self.last_update = self._apply(self.scene, new, force)
            self.scene = new
            self.error = ""
        except (scene_mod.SceneError, FieldError, CellSizeError, profile_mod.ProfileError,
                ValueError) as e:
            self.error = str(e)
        self._version = self.doc.version
        self.update_ms = (time.perf_counter() - t0) * 1e3
        return True

    def _apply(self, old, new, force) -> str:
        if old is None or force or new.explicit or old.explicit or not _eq(old.mesh, new.mesh) \
                or any(not _eq(old.shell.get(k), new.shell.get(k)) for k in CELL_KEYS):
            noise = new.noise(self.time)
            if new.explicit:
                self._renderer(noise.gaussians(), new.background)
            else:
                self._renderer(noise, new.background)
            self.noise = noise
            what = "rebuilt"
        else:
            noise, r = self.noise, self.renderer
            what = []
            if any(not _eq(old.shell.get(k), new.shell.get(k)) for k in PARAM_KEYS) or \
                    not _eq(old.fields, new.fields):
                trial = build(noise.mesh, new.params(), noise.kernel, new.fields,
                              new.profile(), new.base_dir, self._time(new), cells=noise.cells,
                              limits=new.limits)
                noise.params, noise.profile = trial.params, trial.profile
                noise.field_defs, noise.fields, noise.T = trial.field_defs, trial.fields, trial.T
                r.update_fields()
                what.append("fields")
            if not _eq(old.shell.get("kernel"), new.shell.get("kernel")):
                k = new.kernel()
                check_cell_size(noise.params, k, float(np.max(noise.fields["scale"])))
                r.update_kernel(k)
                what.append("kernel")
            what = "+".join(what) or "view"
        self.renderer.background = tuple(float(x) for x in new.background)
        self.renderer.scene_background = self.renderer.background
        # lights, environment, surfaces: the lit preview, its environment unshadowed (K more
        # shadow passes a frame would halve an interactive frame rate; the CLI renders them)
        self.renderer.set_shot(new, env_shadows=0)
        return what

    def _time(self, sc):
        return sc.render.get("time") if self.time is None else self.time

    def set_time(self, t: float):
        """Wind (and any field of t) at time t: re-bake the fields, regenerate on the GPU."""
        self.time = float(t)
        if self.noise is None or self.noise.cells is None or self.error:
            return
        self.noise.bake(self.time)
        self.renderer.update_fields()

    def render(self, method: str, camera, lit: bool = True, **knobs) -> np.ndarray:
        """One frame (float32 (H, W, 4), top row first) of the current scene: lit by its
        lights over its surfaces (``lit=False``: the unlit noise alone)."""
        self.camera = camera
        self.renderer.set_camera(camera)
        return self.renderer.render(method, lit=lit, **knobs)
