"""The ImGui panels of the viewer's window (view, lighting, kernel, shell, paint, reference,
the quit prompt, the brush cursor): a mixin of ``app.App``, every edit through the viewer's
actions (``Viewer.act``), so that a panel does nothing a script could not."""
from __future__ import annotations

import math
import os

import numpy as np

from ..scene import SceneError
from .drawing import PANEL_W
from .paint import BRUSHES

WEIGHTS = (0, 7, 8, 9, 10)
PROFILES = ("uniform", "spot", "stripes", "checker", "image")


class Panels:
    """The panel sections (uses ``self.imgui``, ``self.v``, ``self.wnd``)."""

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
        from realtime.renderer import METHOD_KNOBS, METHODS
        st = v.frame_stats()
        im.text(f"render {st['render_ms']:.1f} ms   frame {st['frame_ms']:.1f} ms   "
                f"kernels {st['kernels']}")
        im.text(f"{st['resolution'][0]} x {st['resolution'][1]}, last update: "
                f"{v.live.last_update} ({v.live.update_ms:.0f} ms)")
        ch, i = im.combo("method", METHODS.index(v.method), list(METHODS))
        if ch:
            v.set_method(METHODS[i])
        applies = METHOD_KNOBS[v.method]     # the widgets of the knobs this method takes
        if "ns" in applies:
            ch, ns = im.slider_int("ns (0: analytic)", int(v.knobs["ns"]), 0, 32)
            if ch:
                v.set_method(v.method, ns=ns)
        if "step" in applies:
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
        if "radius" in applies:
            ch, x = im.slider_float("instance radius (sigmas)", float(v.knobs["radius"] or 1.0),
                                    0.1, 3.0)
            if ch:
                v.set_method(v.method, radius=x)
        if "weight" in applies:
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
