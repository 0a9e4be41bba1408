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

import numpy as np

from .panels import Panels
from .state import Viewer

__all__ = ["App", "Viewer", "main", "make_window"]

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


class App(Panels):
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
