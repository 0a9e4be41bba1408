"""GL drawing of the viewer's window: textures of the frame, the reference and the error map,
drawn at an integer zoom with nearest filtering (the window's pixels are the frame's sRGB
pixels), and the layout of those images beside the panel. A mixin of ``state.Viewer``."""
from __future__ import annotations

import math

import numpy as np

PANEL_W = 400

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



class Drawing:
    """The image textures and their layout (uses the viewer's ``ctx``, ``frame``, ``ref``)."""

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
