"""The viewer's window: moderngl-window (pyglet) + Dear ImGui (imgui-bundle) over ``Viewer``.

``Viewer`` holds the state and every action as a method (save, undo, paint_at, screenshot,
start_reference, request_quit...): the ImGui panel calls them, and so does a ``--script``
(a Python file defining ``run(viewer)``, a generator that yields to let a frame be drawn), which
is how the scripted test drives the real window under Xvfb.

Why this stack: moderngl-window gives a moderngl context in a real window (pyglet, no extra
native dependency) that the realtime renderer uses unchanged; Dear ImGui is the standard
immediate-mode tool UI, and imgui-bundle ships maintained wheels of it for Python. Its
moderngl-window integration predates ImGui 1.92, hence ``imgui_gl``.

Frame: the realtime frame is rendered only when something changed (an edit, the view, the
method, the wind clock) or every frame with "continuous"; it is shown at an integer zoom with
nearest filtering, so the window's pixels are the frame's sRGB pixels.
"""
from __future__ import annotations

import math
import os
import time
from collections import deque

import numpy as np

from .. import imageio
from ..camera import Camera
from ..scene import SceneError
from .background import ReferenceJob, compare
from .camera import ViewCamera
from .edits import Document
from .live import Live
from .paint import BRUSHES, Brush, Surface, dab

PANEL_W = 400
WEIGHTS = (0, 7, 8, 9, 10)
PROFILES = ("uniform", "spot", "stripes", "checker", "image")
QUAD_VS = """
#version 330
uniform vec4 rect;           // x0, y0, x1, y1 in NDC
out vec2 uv;
void main() {
    vec2 c = vec2(gl_VertexID & 1, gl_VertexID >> 1);
    uv = c;                     // the texture is uploaded bottom row first, as GL reads it
    gl_Position = vec4(mix(rect.xy, rect.zw, c), 0.0, 1.0);
}
"""
QUAD_FS = """
#version 330
uniform sampler2D img;
uniform bool srgb;           // the texture is linear float: encode (IEC 61966-2-1) here
in vec2 uv;
out vec4 colour;
void main() {
    vec3 c = texture(img, uv).rgb;
    if (srgb) {
        if (any(isnan(c)) || any(isinf(c))) { colour = vec4(1.0, 0.0, 1.0, 1.0); return; }
        c = clamp(c, 0.0, 1.0);
        c = mix(1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, 12.92 * c, lessThanEqual(c, vec3(0.0031308)));
    }
    colour = vec4(c, 1.0);
}
"""


class Viewer:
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
        self.knobs = {"ns": 0, "weight": 7, "lowpass": None, "radius": 1.0, "step": 0.0}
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

    def _upload(self, name, img):
        """An image as a texture: uint8 sRGB as is, float linear (sRGB-encoded when drawn)."""
        h, w = img.shape[:2]
        dtype = "f4" if img.dtype.kind == "f" else "f1"
        img = np.ascontiguousarray(img[::-1], np.float32 if dtype == "f4" else np.uint8)
        t = self.tex.get(name)
        if t is None or t.size != (w, h) or t.dtype != dtype:
            if t is not None:
                t.release()
            t = self.ctx.texture((w, h), 3, dtype=dtype, alignment=1)
            t.filter = (self._moderngl.NEAREST, self._moderngl.NEAREST)
            self.tex[name] = t
        t.write(img.tobytes(), alignment=1)            # GL: bottom row first

    def layout(self):
        """Where each image panel goes: [(name, x, y, w, h)] in window pixels (top-left)."""
        W, H = self.wnd.buffer_size
        names = ["frame"]
        if self.ref.image is not None:
            names.append("reference")
            if self.ref_cmp is not None:
                names.append("error")
        if self.frame is None:
            return []
        fh, fw = self.frame.shape[:2]
        aw, ah = W - PANEL_W - 8, H - 8
        s = min(aw / (len(names) * fw), ah / fh)
        s = math.floor(s) if s >= 1 else s
        out = []
        for k, n in enumerate(names):
            out.append((n, PANEL_W + 4 + k * int(fw * s), 4, int(fw * s), int(fh * s)))
        return out

    def draw_images(self):
        ctx = self.ctx
        W, H = self.wnd.buffer_size
        if self._images_changed:
            self._images_changed = False
            if self.ref.image is not None:
                self._upload("reference", self.ref.image)
            if self.ref_cmp is not None:
                from ..imageio import heat
                m = self.ref_cmp["flip_map"] if self.show_flip else self.ref_cmp["abs"]
                vmax = 1.0 if self.show_flip else max(float(np.percentile(m, 99)), 1e-6)
                self._upload("error", heat(m, vmax))
        ctx.disable(self._moderngl.BLEND)
        ctx.viewport = (0, 0, W, H)
        for name, x, y, w, h in self.layout():
            t = self.tex.get(name)
            if t is None:
                continue
            t.use(0)
            self.prog["srgb"].value = t.dtype == "f4"
            self.prog["rect"].value = (2 * x / W - 1, 1 - 2 * (y + h) / H,
                                       2 * (x + w) / W - 1, 1 - 2 * y / H)
            self.vao.render(self._moderngl.TRIANGLE_STRIP, vertices=4)

    def labels(self) -> dict:
        out = {"frame": f"realtime {self.method}"}
        if self.ref.image is not None:
            out["reference"] = f"reference {self.ref.spp_done}/{self.ref.spp} spp"
        if self.ref_cmp is not None:
            out["error"] = (f"FLIP {self.ref_cmp['flip']:.4f}" if self.show_flip else
                            f"|difference| (mean {self.ref_cmp['mean_abs']:.4f})")
        return out

    def frame_pixel(self, x, y):
        """Window point -> continuous frame pixel (or None outside the frame panel)."""
        for name, x0, y0, w, h in self.layout():
            if name == "frame" and x0 <= x < x0 + w and y0 <= y < y0 + h:
                fh, fw = self.frame.shape[:2]
                return (x - x0) * fw / w, (y - y0) * fh / h
        return None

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


# ====================================================================== window + UI

def make_window(size=(1280, 800), visible=True):
    import moderngl_window as mglw
    from moderngl_window.conf import settings
    os.environ.setdefault("LP_NUM_THREADS", str(os.cpu_count() or 1))
    settings.WINDOW.update({"class": "moderngl_window.context.pyglet.Window",
                            "gl_version": (4, 3), "size": tuple(size), "vsync": False,
                            "title": "shellnoise view", "exit_key": None, "resizable": True,
                            "aspect_ratio": None, "visible": visible})
    return mglw.create_window_from_settings()


class App:
    """Events and the ImGui panel around a ``Viewer``."""

    def __init__(self, viewer: Viewer):
        from imgui_bundle import imgui
        from .imgui_gl import ImguiRenderer
        self.v, self.wnd = viewer, viewer.wnd
        viewer.app = self
        self.imgui = imgui
        imgui.create_context()
        imgui.get_io().set_ini_filename("")           # no imgui.ini beside the user's files
        self.ui = ImguiRenderer(self.wnd)
        self.drag = None                              # "orbit" | "pan" | "look" | "paint"
        self.keys_down = set()
        w = self.wnd
        w.mouse_position_event_func = self.ui.mouse_position_event
        w.mouse_drag_event_func = self.on_drag
        w.mouse_press_event_func = self.on_press
        w.mouse_release_event_func = self.on_release
        w.mouse_scroll_event_func = self.on_scroll
        w.key_event_func = self.on_key
        w.unicode_char_entered_func = self.ui.unicode_char_entered
        w.resize_func = self.ui.resize
        # the close button asks about unsaved changes: veto pyglet's default close
        pw = getattr(w, "_window", None)
        if pw is not None:
            pw.push_handlers(on_close=self.on_close_button)

    def on_close_button(self):
        self.v.request_quit()
        return True                                    # handled: pyglet does not close

    # events ------------------------------------------------------------------
    def _ui_wants_mouse(self):
        return self.imgui.get_io().want_capture_mouse

    def on_press(self, x, y, button):
        self.ui.mouse_press_event(x, y, button)
        if self._ui_wants_mouse():
            return
        v, m = self.v, self.wnd.mouse
        mods = self.wnd.modifiers
        if button == m.left and v.paint_mode and not mods.alt:
            p = v.frame_pixel(x, y)
            if p is not None:
                self.drag = "paint"
                v.paint_at(*p, new_stroke=True)
        elif button == m.left:
            self.drag = "look" if v.nav == "fly" else "orbit"
        elif button in (m.right, m.middle):
            self.drag = "pan"

    def on_release(self, x, y, button):
        self.ui.mouse_release_event(x, y, button)
        if self.drag == "paint":
            self.v.end_paint()
        self.drag = None

    def on_drag(self, x, y, dx, dy):
        self.ui.mouse_drag_event(x, y, dx, dy)
        v = self.v
        if self.drag == "orbit":
            v.view.orbit(-dx * 0.01, dy * 0.01)
        elif self.drag == "look":
            v.view.look(-dx * 0.005, -dy * 0.005)
        elif self.drag == "pan":
            h = self.wnd.buffer_size[1]
            t = 2 * math.tan(math.radians(v.view.fov_y_deg) / 2) / h
            v.view.pan(-dx * t, dy * t)
        elif self.drag == "paint":
            p = v.frame_pixel(x, y)
            if p is not None:
                v.paint_at(*p)
            return
        else:
            return
        v.touch()

    def on_scroll(self, xo, yo):
        self.ui.mouse_scroll_event(xo, yo)
        if not self._ui_wants_mouse():
            self.v.view.zoom(0.9 ** yo)
            self.v.touch()

    def on_key(self, key, action, mods):
        self.ui.key_event(key, action, mods)
        k = self.wnd.keys
        if action == k.ACTION_RELEASE:
            self.keys_down.discard(key)
            return
        if action != k.ACTION_PRESS:
            return
        self.keys_down.add(key)
        if self.imgui.get_io().want_capture_keyboard:
            return
        v = self.v
        if key == k.F12:
            v.screenshot()
        elif mods.ctrl and key == k.S:
            v.save()
        elif mods.ctrl and key == k.Z:
            v.undo()
        elif mods.ctrl and key == k.Y:
            v.redo()
        elif key == k.ESCAPE or (mods.ctrl and key == k.Q):
            v.request_quit()

    def fly_keys(self, dt):
        v, k = self.v, self.wnd.keys
        if v.nav != "fly" or self.imgui.get_io().want_capture_keyboard:
            return
        step = v.view.distance * dt
        f = (k.W in self.keys_down) - (k.S in self.keys_down)
        r = (k.D in self.keys_down) - (k.A in self.keys_down)
        u = (k.E in self.keys_down) - (k.Q in self.keys_down)
        if f or r or u:
            v.view.fly(f * step, r * step, u * step)
            v.touch()

    # panel ---------------------------------------------------------------------
    def panel(self):
        im, v, doc = self.imgui, self.v, self.v.doc
        W, H = self.wnd.buffer_size
        im.set_next_window_pos((0, 0))
        im.set_next_window_size((PANEL_W, H))
        im.begin("shellnoise", flags=im.WindowFlags_.no_move | im.WindowFlags_.no_resize |
                 im.WindowFlags_.no_collapse)
        im.push_item_width(PANEL_W * 0.55)
        im.text(os.path.basename(doc.path) + (" *" if doc.dirty else ""))
        if im.button("Save"):
            self._try(v.save)
        im.same_line()
        if im.button("Undo"):
            v.undo()
        im.same_line()
        if im.button("Redo"):
            v.redo()
        im.same_line()
        if im.button("Reload"):
            v.reload()
        im.same_line()
        if im.button("Screenshot (F12)"):
            self._try(v.screenshot)
        _, v.save_as = im.input_text("##saveas", v.save_as)
        im.same_line()
        if im.button("Save as"):
            self._try(v.save, v.save_as)
        col = (1.0, 0.45, 0.4, 1.0) if ("refused" in v.status or "error" in v.status or
                                        v.live.error) else (0.7, 0.85, 0.7, 1.0)
        im.push_text_wrap_pos(PANEL_W - 10)
        im.text_colored(col, v.status)
        im.pop_text_wrap_pos()
        self.view_section()
        self.lighting_section()
        self.kernel_section()
        self.shell_section()
        self.paint_section()
        self.reference_section()
        im.pop_item_width()
        im.end()
        self.prompt()

    def header(self, label, default_open=False):
        im = self.imgui
        if self.v.expand_all:
            im.set_next_item_open(True)
        return im.collapsing_header(label, flags=im.TreeNodeFlags_.default_open if default_open
                                    else 0)

    def _try(self, fn, *a):
        try:
            fn(*a)
        except (SceneError, OSError, ValueError) as e:
            self.v.status = f"error: {e}"

    def _edit(self, changed, fn, *a, **k):
        """A widget edit: merged into one undo entry while the widget is being dragged."""
        im = self.imgui
        if changed:
            self.v.doc.merging = im.is_item_active()
            self.v.act(fn, *a, **k)
        if im.is_item_deactivated():
            self.v.doc.end_merge()

    def view_section(self):
        im, v = self.imgui, self.v
        if not self.header("View and method", True):
            return
        from realtime import METHODS
        st = v.frame_stats()
        im.text(f"render {st['render_ms']:.1f} ms   frame {st['frame_ms']:.1f} ms   "
                f"kernels {st['kernels']}")
        im.text(f"{st['resolution'][0]} x {st['resolution'][1]}, last update: "
                f"{v.live.last_update} ({v.live.update_ms:.0f} ms)")
        ch, i = im.combo("method", METHODS.index(v.method), list(METHODS))
        if ch:
            v.set_method(METHODS[i])
        if v.method != "raymarch":
            ch, ns = im.slider_int("ns (0: analytic)", int(v.knobs["ns"]), 0, 32)
            if ch:
                v.set_method(v.method, ns=ns)
        else:
            ch, x = im.drag_float("step (0: auto)", float(v.knobs["step"]), 1e-4, 0.0, 1.0, "%.4f")
            if ch:
                v.set_method(v.method, step=max(0.0, x))
        lp0 = v.knobs["lowpass"]
        if lp0 is None:                      # the method's default filter variance
            from realtime.renderer import LOWPASS
            from realtime.footprint import PIXEL_VARIANCE
            lp0 = LOWPASS if v.method == "raymarch" else PIXEL_VARIANCE
        ch, lp = im.slider_float("pixel filter (px^2)", float(lp0), 0.0, 2.0)
        if ch:
            v.set_method(v.method, lowpass=lp)
        if v.method == "instancing":
            ch, x = im.slider_float("instance radius", float(v.knobs["radius"]), 0.1, 3.0)
            if ch:
                v.set_method(v.method, radius=x)
        if v.method in ("oit", "hybrid"):
            ch, wi = im.combo("weight T(p)", WEIGHTS.index(v.knobs["weight"]),
                              ["constant", "Eq. 7", "Eq. 8", "Eq. 9", "Eq. 10"])
            if ch:
                v.set_method(v.method, weight=WEIGHTS[wi])
        ch, s = im.slider_float("resolution scale", v.res_scale, 0.25, 4.0)
        if ch:
            v.res_scale = s
            v.touch()
        _, v.interactive_scale = im.slider_float("while dragging", v.interactive_scale, 0.25, 1.0)
        ch, fly = im.checkbox("fly (WASD QE, drag to look)", v.nav == "fly")
        if ch:
            v.nav = "fly" if fly else "orbit"
        _, v.continuous = im.checkbox("continuous", v.continuous)
        if im.button("Reset view"):
            v.reset_view()
        im.same_line()
        if im.button("Scene camera = this view"):
            v.act(v.view_to_scene)

    def lighting_section(self):
        """Lit preview toggle; the first directional light's direction as azimuth / elevation
        (an edit of the scene's [[light]], saved with it)."""
        im, v, doc = self.imgui, self.v, self.v.doc
        sc = doc.scene
        if sc is None or not (sc.lights or sc.environment is not None or sc.surfaces()) \
                or not self.header("Lighting"):
            return
        ch, lit = im.checkbox("lit preview (off: the unlit noise)", v.lit)
        if ch:
            v.lit = lit
            v.touch()
        for i, L in enumerate(sc.lights):
            if L.type != "directional":
                continue
            d = -np.asarray(L.direction, float)            # towards the light
            d /= np.linalg.norm(d)
            az = float(np.degrees(np.arctan2(d[0], d[2])))
            el = float(np.degrees(np.arcsin(np.clip(d[1], -1.0, 1.0))))
            ch, (az, el) = im.slider_float2(f"sun azimuth, elevation##{i}", [az, el], -180.0, 180.0)
            a, e = np.radians(az), np.radians(float(np.clip(el, -89.9, 89.9)))
            to = [np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)]
            self._edit(ch, doc.set_light, i, direction=[-float(x) for x in to])
            break

    def kernel_section(self):
        im, v, doc = self.imgui, self.v, self.v.doc
        if doc.scene.mesh is None or not self.header("Kernel"):
            return
        v.kernel_preview()
        if "kernel" in v.tex:
            ref = self.ui.register(v.tex["kernel"])
            im.image(ref, (128, 128))
            im.same_line()
            im.text_wrapped(f"the kernel alone, side view\n(masses x {v.preview_gain:.3g} "
                            "for visibility)")
        gs = doc.gaussians
        for i, g in enumerate(gs):
            im.push_id(i)
            if v.expand_all:
                im.set_next_item_open(True)
            if im.tree_node(f"Gaussian {i}"):
                for key, lo, hi, spd in (("offset", -1.0, 1.0, 1e-4), ("rotation", -180, 180, 0.5),
                                         ("scales", 0.0, 1.0, 1e-4)):
                    val = list(map(float, g.get(key, (0.0, 0.0, 0.0))))
                    ch, val = im.drag_float3(key, val, spd, lo, hi, "%.4f")
                    self._edit(ch, doc.set_gaussian, i, **{key: list(val)})
                ch, m = im.input_float("mass", float(g.get("mass", 1.0)), 0.0, 0.0, "%.3e")
                self._edit(ch, doc.set_gaussian, i, mass=m)
                c = list(map(float, np.broadcast_to(g.get("colour", (1, 1, 1)), (3,))))
                ch, c = im.color_edit3("colour", c)
                self._edit(ch, doc.set_gaussian, i, colour=list(c))
                if len(gs) > 1 and im.button("Remove"):
                    v.act(doc.remove_gaussian, i)
                im.tree_pop()
            im.pop_id()
        if im.button("Add Gaussian"):
            v.act(doc.add_gaussian, len(gs) - 1 if gs else None)

    def shell_section(self):
        im, v, doc = self.imgui, self.v, self.v.doc
        if doc.scene.mesh is None or not self.header("Shell"):
            return
        sh = doc.scene.shell
        ch, x = im.drag_float("cell size", float(sh.get("cell_size", 0.05)), 1e-4, 1e-4, 10.0,
                              "%.4f")
        self._edit(ch, doc.set_shell, cell_size=x)
        ch, x = im.drag_float("impulses / cell", float(sh.get("impulses_per_cell", 1.0)),
                              0.05, 0.0, 64.0)
        self._edit(ch, doc.set_shell, impulses_per_cell=x)
        ch, x = im.input_int("seed", int(sh.get("seed", 0)))
        self._edit(ch, doc.set_shell, seed=max(0, x))
        ch, x = im.drag_float2("height offset", list(map(float, sh.get("height", (0, 0)))),
                               1e-4, 0.0, 1.0, "%.4f")
        self._edit(ch, doc.set_shell, height=[x[0], max(x)])
        for key, lo, hi in (("bend_jitter", 0.0, 90.0), ("spin_jitter", 0.0, 180.0),
                            ("scale_jitter", 0.0, 0.99)):
            ch, x = im.slider_float(key.replace("_", " "), float(sh.get(key, 0.0 if key !=
                                                                        "spin_jitter" else 180)),
                                    lo, hi)
            self._edit(ch, doc.set_shell, **{key: x})
        f = doc.scene.fields
        for key in ("bend", "spin"):
            cur = f.get(key, 0.0)
            if isinstance(cur, (int, float)):
                ch, x = im.slider_float(f"{key} (deg)", float(cur), -90.0 if key == "bend" else
                                        -180.0, 90.0 if key == "bend" else 180.0)
                self._edit(ch, doc.set_field, key, x)
            else:
                im.text(f"{key}: {cur if not isinstance(cur, dict) else cur.get('type')}")
                im.same_line()
                if im.small_button(f"make constant##{key}"):
                    v.act(doc.set_field, key, 0.0)
        prof = sh.get("profile", "uniform")
        kind = prof if isinstance(prof, str) else prof.get("type", "uniform")
        ch, i = im.combo("profile", PROFILES.index(kind) if kind in PROFILES else 0, list(PROFILES))
        if ch:
            v.act(doc.set_profile, {"uniform": "uniform",
                                    "spot": {"type": "spot", "radius": 0.15, "softness": 0.05},
                                    "stripes": {"type": "stripes", "width": 0.3, "angle": 0.0},
                                    "checker": {"type": "checker", "cells": 2},
                                    "image": {"type": "image", "file": v.profile_file}}[PROFILES[i]])
        if kind == "image" or PROFILES[i] == "image":
            _, v.profile_file = im.input_text("image (.png/.npy)", v.profile_file)
            im.same_line()
            if im.small_button("load"):
                v.act(doc.set_profile, {"type": "image", "file": v.profile_file})
        if isinstance(prof, dict):
            for key in [k for k in prof if k not in ("type", "file")]:
                if isinstance(prof[key], (int, float)):
                    ch, x = im.drag_float(f"profile {key}", float(prof[key]), 0.005, 0.0, 64.0)
                    spec = dict(prof)
                    spec[key] = int(round(x)) if isinstance(prof[key], int) else x
                    self._edit(ch, doc.set_profile, spec)
        # wind
        o = f.get("orientation")
        wind = isinstance(o, dict) and o.get("type") == "wind"
        ch, on = im.checkbox("wind (orientation)", wind)
        if ch:
            v.act(doc.set_wind) if on else v.act(doc.set_field, "orientation", [0.0, 0.0, 0.0])
        if wind:
            d = list(map(float, o.get("direction", (1, 0, 0))))
            ch, d = im.drag_float3("direction", d, 0.01, -1.0, 1.0)
            self._edit(ch, doc.set_wind, direction=list(d))
            for key, hi in (("strength", 2.0), ("frequency", 10.0), ("speed", 5.0), ("gust", 2.0)):
                ch, x = im.slider_float(key, float(o.get(key, 0.5)), 0.0, hi)
                self._edit(ch, doc.set_wind, **{key: x})
            ch, v.animate = im.checkbox(f"animate (t = {v.clock:.2f} s)", v.animate)

    def paint_section(self):
        im, v = self.imgui, self.v
        if v.doc.scene.mesh is None or not self.header("Paint"):
            return
        _, v.paint_mode = im.checkbox("paint with the left button (alt: orbit)", v.paint_mode)
        b = v.brush
        ch, i = im.combo("field", BRUSHES.index(b.field), list(BRUSHES))
        if ch:
            v.end_paint()
            b.field = BRUSHES[i]
        _, b.radius = im.drag_float("radius", b.radius, 0.002, 1e-4, 100.0, "%.3f")
        _, b.strength = im.slider_float("strength", b.strength, 0.0, 1.0)
        if b.field == "colour":
            _, c = im.color_edit3("value", list(b.value))
            b.value = tuple(c)
        elif b.field == "scale":
            _, x = im.slider_float("scale", b.value[0], 0.05, 3.0)
            b.value = (x, x, x)
        elif b.field != "orientation":
            lo, hi = {"density": (0.0, 1.0), "bend": (-90.0, 90.0), "spin": (-180.0, 180.0)}[b.field]
            _, x = im.slider_float("value", float(np.clip(b.value[0], lo, hi)), lo, hi)
            b.value = (x,) + tuple(b.value[1:])
        else:
            im.text("comb: drag along the surface")

    def reference_section(self):
        im, v = self.imgui, self.v
        if not self.header("Reference (Mitsuba)", True):
            return
        ch, x = im.input_int("spp", v.ref_spp)
        if ch:
            v.ref_spp = max(1, x)
        if im.button("Render reference"):
            self._try(v.start_reference)
        if v.ref.running:
            im.same_line()
            if im.button("Cancel"):
                v.ref.cancel()
        r = v.ref
        if r.state != "idle":
            im.progress_bar(r.progress, (PANEL_W - 20, 0), f"{r.state} {r.spp_done}/{r.spp} spp "
                            f"{r.seconds:.1f} s")
        if v.ref_cmp is not None:
            im.text(f"mean FLIP {v.ref_cmp['flip']:.4f}   RMSE {v.ref_cmp['rmse']:.4f}")
            ch, v.show_flip = im.checkbox("error map: FLIP (else |difference|)", v.show_flip)
            if ch:
                v._images_changed = True
        if r.state == "failed":
            im.text_wrapped(r.log[-400:])

    def prompt(self):
        im, v = self.imgui, self.v
        if v.prompt is None:
            return
        title = "Recover edits" if v.prompt == "recover" else "Unsaved changes"
        im.open_popup(title)
        im.set_next_window_pos((self.wnd.buffer_size[0] / 2 - 160, self.wnd.buffer_size[1] / 3))
        if im.begin_popup_modal(title, None, im.WindowFlags_.always_auto_resize)[0]:
            if v.prompt == "recover":
                im.text(f"{os.path.basename(v.doc.path)}: a session ended with unsaved edits.")
                choices = (("Recover", "recover"), ("Discard", "discard"))
            else:
                im.text(f"{os.path.basename(v.doc.path)} has unsaved changes.")
                choices = (("Save", "save"), ("Discard", "discard"), ("Cancel", "cancel"))
            for label, choice in choices:
                if im.button(label):
                    self._try(v.answer, choice)
                    im.close_current_popup()
                im.same_line()
            im.end_popup()

    def brush_cursor(self):
        """The brush's footprint under the mouse while painting (a circle on the frame)."""
        v, im = self.v, self.imgui
        if not v.paint_mode or v.surface is None or im.get_io().want_capture_mouse:
            return
        mx, my = im.get_io().mouse_pos
        if (mx, my) != getattr(self, "_cursor_at", None):
            self._cursor_at, self._cursor = (mx, my), None
            p = v.frame_pixel(mx, my)
            if p is not None:
                o, d = v.pixel_ray(*p)
                hit = v.surface.pick(o, d)
                if hit is not None:
                    cam = v.frame_camera
                    depth = float((hit - o) @ cam.basis()[2])
                    zoom = v.layout()[0][4] / cam.height
                    self._cursor = v.brush.radius / (depth * math.tan(math.radians(
                        cam.fov_y_deg) / 2)) * cam.height / 2 * zoom
        if getattr(self, "_cursor", None):
            im.get_foreground_draw_list().add_circle((mx, my), self._cursor, 0xFF40E0FF, 48, 1.5)

    # frame -----------------------------------------------------------------
    def frame(self, dt: float):
        v = self.v
        t = [time.perf_counter()]
        self.fly_keys(dt)
        v.set_interacting(self.drag is not None or
                          self.imgui.is_any_item_active())
        v.update(dt)
        t.append(time.perf_counter())
        rendered = v.render()
        t.append(time.perf_counter())
        self.wnd.use()
        self.wnd.clear(0.1, 0.1, 0.11)
        v.draw_images()
        self.imgui.get_io().delta_time = max(dt, 1e-4)
        self.imgui.new_frame()
        self.panel()
        self.brush_cursor()
        dl, labels = self.imgui.get_background_draw_list(), v.labels()
        for k, (name, x, y, w, h) in enumerate(v.layout()):
            dl.add_text((x, y + h + 2 + 16 * (k % 2)), 0xFFDDDDDD, labels.get(name, name))
        self.imgui.render()
        self.ui.render(self.imgui.get_draw_data())
        t.append(time.perf_counter())
        self.wnd.swap_buffers()
        t.append(time.perf_counter())
        # where a frame's time goes (ms): edits/sync, realtime render, images + UI, swap
        v.timing = dict(zip(("update", "render", "ui", "swap"), np.diff(t) * 1e3))
        if rendered:
            v.frame_ms.append((t[-1] - t[0]) * 1e3)


def main(args) -> int:
    wnd = make_window(tuple(args.size))
    viewer = Viewer(args.scene, wnd, args.method, getattr(args, "screenshots", None))
    app = App(viewer)
    script = None
    if args.script:
        ns: dict = {"__file__": args.script}
        with open(args.script, encoding="utf-8") as f:
            exec(compile(f.read(), args.script, "exec"), ns)
        script = ns["run"](viewer)
    n, t_last, status = 0, time.perf_counter(), 0
    try:
        while not viewer.closed and not wnd.is_closing:
            now = time.perf_counter()
            app.frame(now - t_last)
            t_last = now
            n += 1
            if script is not None:
                try:
                    next(script)
                except StopIteration as e:
                    status = int(e.value or 0)
                    break
            if args.frames and n >= args.frames:
                break
            if script is None and not (viewer.need_render or viewer.continuous or
                                       viewer.animate or viewer.ref.running):
                time.sleep(1 / 120)            # idle: do not spin a core
    finally:
        viewer.ref.cleanup()
        app.ui.shutdown()
        wnd.destroy()
    return status
