"""The viewer's state and every action as a method (save, undo, paint_at, screenshot,
start_reference, request_quit...): the ImGui panels call them, and so does a ``--script``.
GL drawing is the ``drawing.Drawing`` mixin; the window and its panels are ``app``."""
from __future__ import annotations

import os
import time
from collections import deque

import numpy as np

from .. import imageio
from ..camera import Camera
from ..scene import SceneError
from .background import ReferenceJob, compare
from .camera import ViewCamera
from .drawing import QUAD_FS, QUAD_VS, Drawing
from .edits import Document
from .live import Live
from .paint import Brush, Surface, dab


class Viewer(Drawing):
    def __init__(self, path: str, wnd, method: str = "oit", screenshots: str | None = None):
        import moderngl
        self.wnd, self.ctx = wnd, wnd.ctx
        self.doc = Document(path)
        self.view = ViewCamera.from_camera(self.doc.scene.camera)
        self.res_scale = 1.0
        self.interacting = False
        self.interactive_scale = 0.5          # drags render at half resolution (1: off)
        self.frame_camera = None              # the camera of the frame on screen
        self.method = method
        # lowpass None: each method's own pixel filter (the splatting methods' pixel box)
        # None: the method's default (lowpass: its pixel filter; radius: instancing's shapes of
        # each kernel's coverage)
        self.knobs = {"ns": 0, "weight": 7, "lowpass": None, "radius": None, "step": 0.0}
        from realtime import defaults           # the method's measured defaults, where it has them
        self.knobs.update({k: v for k, v in defaults.knobs(method).items() if k in self.knobs})
        self.lit = True                 # lit preview (the scene's lights and surfaces)
        self.live = Live(self.doc, self.camera(), ctx=self.ctx)
        self.frame = None
        self.frame_ms = deque(maxlen=30)      # whole window frames that rendered
        self.render_ms = deque(maxlen=30)     # the realtime render inside them
        self.need_render = True
        self.continuous = False
        self.animate = False
        self.clock = 0.0
        self.nav = "orbit"
        self.brush = Brush()
        self.paint_mode = False
        self._surface = None
        self._last_hit = None
        self.ref = ReferenceJob()
        self.ref_spp = 64
        self.ref_cmp = None
        self.show_flip = True
        self.prompt = None                    # "quit" | "reload" while asking about changes
        self.closed = False
        self.status = f"opened {self.doc.path}"
        self.shots = screenshots or os.path.join(os.path.dirname(self.doc.path), "screenshots")
        self.n_shots = 0
        self.save_as = self.doc.path
        self.prog = self.ctx.program(vertex_shader=QUAD_VS, fragment_shader=QUAD_FS)
        self.vao = self.ctx.vertex_array(self.prog, [])
        self.tex = {}
        self._moderngl = moderngl
        self.preview = None
        self._preview_version = -1
        self.timing = {}
        self.expand_all = False               # scripts: open every panel section
        self.preview_gain = 1.0
        prof = self.doc.scene.shell.get("profile")
        self.profile_file = prof.get("file", "") if isinstance(prof, dict) else ""
        self._images_changed = False          # reference / error map to upload
        self.app = None                       # the App (events), when there is a window
        self.autosave_s = 15.0                # unsaved edits autosaved this often (recovery)
        self._autosaved = (self.doc.version, time.perf_counter())
        if Document.has_recovery(path):
            self.prompt = "recover"
            self.status = "unsaved edits of a session that ended early were found"

    # ------------------------------------------------------------------ view
    def camera(self, full: bool = False) -> Camera:
        """The view at the render resolution (scaled down while interacting, unless full)."""
        w, h = self.view.resolution
        s = self.res_scale * (self.interactive_scale if self.interacting and not full else 1.0)
        return self.view.camera((max(8, int(round(w * s))), max(8, int(round(h * s)))))

    def set_interacting(self, on: bool):
        """While the mouse drags or a widget is held, frames render at ``interactive_scale``;
        the full resolution frame follows when it ends."""
        if on != self.interacting:
            self.interacting = on
            if not on and self.interactive_scale != 1.0:
                self.touch()

    def touch(self):
        self.need_render = True

    def set_method(self, method: str, **knobs):
        from realtime import METHODS
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}")
        if method != self.method or knobs:
            self.frame_ms.clear()          # the figures on screen are this method's
            self.render_ms.clear()
        self.method = method
        self.knobs.update(knobs)
        self.touch()

    def knobs_for(self, method=None) -> dict:
        from realtime.renderer import METHOD_KNOBS
        applies = METHOD_KNOBS[method or self.method]
        kind = {"ns": int, "weight": int, "lowpass": float, "radius": float, "step": float}
        k = {name: kind.get(name, lambda x: x)(v) for name, v in self.knobs.items() if name in applies
             and v is not None and not (name == "step" and v <= 0)}    # None, step 0: defaults
        return k

    def reset_view(self):
        self.view = ViewCamera.from_camera(self.doc.scene.camera)
        self.touch()

    def view_to_scene(self):
        """Edit: the scene's [camera] becomes the current view (undoable)."""
        self.doc.set_camera(self.view.camera())
        self.status = "scene camera set to this view"

    # ------------------------------------------------------------------ document
    def act(self, fn, *a, **k):
        """Run an edit; an invalid one is reported in the status line (and not applied)."""
        try:
            fn(*a, **k)
            self.touch()
            return True
        except (SceneError, ValueError) as e:
            self.status = f"refused: {e}"
            return False

    def save(self, path: str | None = None) -> str:
        p = self.doc.save(path)
        self.status = f"saved {p}"
        return p

    def undo(self):
        label = self.doc.undo()
        self.status = f"undo: {label}" if label else "nothing to undo"
        self.touch()

    def redo(self):
        label = self.doc.redo()
        self.status = f"redo: {label}" if label else "nothing to redo"
        self.touch()

    def reload(self, discard: bool = False):
        """Read the scene file again (asks first when there are unsaved changes)."""
        if self.doc.dirty and not discard:
            self.prompt = "reload"
            return False
        self.doc.close()
        if discard:
            self.doc.discard_recovery()
        self._open(Document(self.doc.path))
        self.status = f"reloaded {self.doc.path}"
        self.touch()
        return True

    def _open(self, doc):
        """A new document in the window (the old renderer's GPU memory released)."""
        if self.live.renderer is not None:
            self.live.renderer.release()
        self.doc = doc
        self.live = Live(self.doc, self.camera(), ctx=self.ctx)
        self._surface = None
        self._preview_version = -1
        self.touch()

    def request_quit(self):
        """Quit, or ask first when there are unsaved changes."""
        if self.doc.dirty:
            self.prompt = "quit"
            return False
        self._close()
        return True

    def answer(self, choice: str):
        """The prompts: unsaved changes ("save", "discard" or "cancel") and recovery of a
        crashed session's edits ("recover" or "discard")."""
        what, self.prompt = self.prompt, None
        if what == "recover":
            if choice == "recover":
                self._open(Document.recover(self.doc.path))
                self.status = "recovered the unsaved edits (not saved yet)"
                self.touch()
            else:
                self.doc.discard_recovery()
            return
        if choice == "cancel" or what is None:
            return
        if choice == "save":
            self.save()
        if what == "quit":
            self._close()
        elif what == "reload":
            self.reload(discard=True)

    def _close(self):
        self.ref.cleanup()
        self.doc.close()
        self.doc.discard_recovery()          # saved, or discarded on purpose
        self.closed = True

    def autosave(self, force: bool = False):
        """Write the recovery copy of unsaved edits (every ``autosave_s`` while dirty)."""
        v, t = self._autosaved
        if self.doc.stroke_field is not None or not self.doc.dirty or v == self.doc.version:
            return False
        if not force and time.perf_counter() - t < self.autosave_s:
            return False
        try:
            self.doc.write_recovery()
        except OSError as e:
            self.status = f"autosave failed: {e}"
            return False
        self._autosaved = (self.doc.version, time.perf_counter())
        return True

    # ------------------------------------------------------------------ painting
    @property
    def surface(self) -> Surface | None:
        if self._surface is None and self.doc.scene.mesh is not None:
            self._surface = Surface(self.doc.scene.load_mesh())
        return self._surface

    def pixel_ray(self, px, py):
        """The ray through pixel (px, py) of the frame on screen."""
        cam = self.frame_camera or self.camera()
        return np.asarray(cam.origin, np.float64), cam.ray_directions(px, py)

    def paint_at(self, px: float, py: float, new_stroke: bool = False) -> bool:
        """A dab at frame pixel (px, py) (continuous coordinates, row 0 at the top)."""
        s = self.surface
        if s is None:
            self.status = "painting needs a mesh scene"
            return False
        o, d = self.pixel_ray(px, py)
        hit = s.pick(o, d)
        if hit is None:
            return False
        name = self.brush.field
        if new_stroke or self.doc.stroke_field != name:
            self.doc.end_stroke()
            spec = self.doc.raw().get("fields", {}).get(name)
            self.doc.begin_stroke(name, lambda: s.initial(name, spec, self.doc.base_dir,
                                                          self.live._time(self.doc.scene)))
            self._last_hit = None
        arr = self.doc._stroke[2]
        direction = None if self._last_hit is None else hit - self._last_hit
        if name == "orientation" and direction is None:
            self._last_hit = hit
            return True
        dab(arr, s, hit, self.brush, direction)
        self._last_hit = hit
        self.doc.version += 1          # the live view follows the stroke
        self.touch()
        return True

    def end_paint(self):
        try:
            self.doc.end_stroke()
        except SceneError as e:
            self.status = f"refused: {e}"
        self._last_hit = None
        self.touch()

    # ------------------------------------------------------------------ reference
    def start_reference(self, spp: int | None = None):
        self.ref_cmp = None
        self.ref.start(self.doc, self.camera(full=True), spp or self.ref_spp, time=self.live.time)
        self.status = "reference started"

    def _update_reference(self):
        was = self.ref.state
        if self.ref.poll() and self.ref.image is not None:
            self._images_changed = True
            # compare with the realtime frame of the same view, rendered now
            cam = self.ref.camera
            if self.ref.image.shape[:2] == (cam.height, cam.width):
                frame = self.live.render(self.method, cam, lit=self.lit, **self.knobs_for())
                self.ref_cmp = compare(self.ref.image, frame)
                self.ref_cmp["frame"] = frame
                self.touch()
        if was == "running" and self.ref.state != "running":
            self.status = f"reference {self.ref.state} ({self.ref.spp_done} spp, " \
                          f"{self.ref.seconds:.1f} s)" + (f", mean FLIP {self.ref_cmp['flip']:.4f}"
                                                          if self.ref_cmp else "")

    # ------------------------------------------------------------------ screenshots
    def screenshot(self, stem: str | None = None) -> dict:
        """The realtime frame as EXR (linear) and PNG, and the whole window as PNG."""
        os.makedirs(self.shots, exist_ok=True)
        self.n_shots += 1
        stem = stem or (f"{os.path.splitext(os.path.basename(self.doc.path))[0]}-"
                        f"{time.strftime('%Y%m%d-%H%M%S')}-{self.n_shots}")
        base = os.path.join(self.shots, stem)
        out = {"exr": base + ".exr", "png": base + ".png", "window": base + "-window.png"}
        cam = self.frame_camera
        imageio.write_exr(out["exr"], self.frame, {"method": self.method, "knobs":
                                                   self.knobs_for(), "origin": cam.origin,
                                                   "target": cam.target, "fov_y": cam.fov_y_deg})
        imageio.write_png(out["png"], self.frame[..., :3])
        imageio.write_png(out["window"], self.read_window(), linear=False)
        self.status = f"screenshot {base}.*"
        return out

    def read_window(self) -> np.ndarray:
        """The window's pixels (H, W, 3) uint8, top row first (what the last frame showed)."""
        fbo = self.wnd.fbo
        w, h = fbo.size
        a = np.frombuffer(fbo.read(components=3, alignment=1), np.uint8).reshape(h, w, 3)
        return np.ascontiguousarray(a[::-1])

    # ------------------------------------------------------------------ frame
    def update(self, dt: float):
        self.autosave()
        if self.animate:
            self.clock += dt
            self.live.set_time(self.clock)
            self.touch()
        if self.live.sync():
            self.touch()
            if self.live.error:
                self.status = f"scene: {self.live.error}"
        self._update_reference()

    def render(self) -> bool:
        """Render the realtime frame if needed; returns whether it did."""
        if not (self.need_render or self.continuous) or self.live.renderer is None:
            return False
        t0 = time.perf_counter()
        cam = self.camera()
        try:
            self.frame = self.live.render(self.method, cam, lit=self.lit, **self.knobs_for())
            self.frame_camera = cam
        except Exception as e:  # noqa: BLE001 - a renderer failure keeps the window alive
            self.status = f"error: {self.method}: {type(e).__name__}: {str(e)[:300]}"
            self.need_render = False
            return False
        self.render_ms.append((time.perf_counter() - t0) * 1e3)
        self._upload("frame", self.frame[..., :3])        # linear: encoded by the shader
        self.need_render = False
        return True

    # ------------------------------------------------------------------ kernel preview
    def kernel_preview(self):
        """A small render of the kernel alone (its own Renderer, redone on kernel edits)."""
        if self._preview_version == self.doc.version or self.doc.scene.mesh is None:
            return self.preview
        self._preview_version = self.doc.version
        try:
            from realtime import Renderer
            from ..kernel_preview import kernel_preview
            gs, cam, self.preview_gain = kernel_preview(self.doc.scene.kernel(),
                                                        self.doc.scene.params().truncation)
            if self.preview is None:
                self.preview = Renderer(gs, cam, (0.12, 0.12, 0.14), ctx=self.ctx)
            else:
                self.preview.set_gaussians(gs)
                self.preview.set_camera(cam)
            img = self.preview.render("sorted")
            self._upload("kernel", imageio.to_srgb8(img[..., :3]))    # drawn by ImGui: sRGB8
        except Exception as ex:  # noqa: BLE001 - the preview must never stop the viewer
            self.status = f"kernel preview: {ex}"
        return self.preview

    # ------------------------------------------------------------------ benchmark
    def frame_stats(self) -> dict:
        med = lambda d: float(np.median(d)) if d else float("nan")   # noqa: E731
        return {"frame_ms": med(self.frame_ms), "render_ms": med(self.render_ms),
                "kernels": self.live.kernels, "method": self.method,
                "resolution": (self.frame_camera or self.camera()).resolution}
