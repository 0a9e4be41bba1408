"""Dear ImGui drawn with moderngl, for imgui-bundle >= 1.92 (ImGui 1.92's dynamic textures).

moderngl-window 3.1's ``integrations.imgui_bundle`` was written for ImGui 1.91: it asks the
font atlas for ``get_tex_data_as_rgba32``, which ImGui 1.92 removed (the atlas now grows at run
time and the renderer creates/updates textures on request: ``ImGuiBackendFlags_RendererHasTextures``).
This module keeps its input mixin (keys, mouse) and replaces the texture handling and the draw
loop with the 1.92 protocol, in moderngl (no PyOpenGL): the port of
``ImGui_ImplOpenGL3_UpdateTexture`` / ``RenderDrawData`` for what a viewer needs.
"""
from __future__ import annotations

import ctypes

import moderngl
import numpy as np
from imgui_bundle import imgui
from moderngl_window.integrations.imgui_bundle import ModernglWindowMixin

VERT = """
#version 330
uniform mat4 ProjMtx;
in vec2 Position; in vec2 UV; in vec4 Color;
out vec2 Frag_UV; out vec4 Frag_Color;
void main() { Frag_UV = UV; Frag_Color = Color; gl_Position = ProjMtx * vec4(Position.xy, 0, 1); }
"""
FRAG = """
#version 330
uniform sampler2D Texture;
in vec2 Frag_UV; in vec4 Frag_Color;
out vec4 Out_Color;
void main() { Out_Color = Frag_Color * texture(Texture, Frag_UV.st); }
"""


class ImguiRenderer(ModernglWindowMixin):
    """Forward the window's events to these methods (the mixin's), call ``render`` each frame."""

    def __init__(self, wnd):
        self.wnd, self.ctx = wnd, wnd.ctx
        self.io = imgui.get_io()
        self.io.backend_flags |= imgui.BackendFlags_.renderer_has_textures
        mx = self.ctx.info["GL_MAX_TEXTURE_SIZE"]
        pio = imgui.get_platform_io()
        pio.renderer_texture_max_width = pio.renderer_texture_max_height = int(mx)
        self.prog = self.ctx.program(vertex_shader=VERT, fragment_shader=FRAG)
        self.prog["Texture"].value = 0
        self.vbo = self.ctx.buffer(reserve=imgui.VERTEX_SIZE * 65536, dynamic=True)
        self.ibo = self.ctx.buffer(reserve=imgui.INDEX_SIZE * 65536, dynamic=True)
        self.vao = self.ctx.vertex_array(self.prog, [(self.vbo, "2f 2f 4f1", "Position", "UV",
                                                      "Color")],
                                         index_buffer=self.ibo, index_element_size=imgui.INDEX_SIZE)
        self.textures: dict[int, moderngl.Texture] = {}      # GL name -> texture
        keys = wnd.keys
        self.REVERSE_KEYMAP = {
            keys.TAB: imgui.Key.tab, keys.LEFT: imgui.Key.left_arrow,
            keys.RIGHT: imgui.Key.right_arrow, keys.UP: imgui.Key.up_arrow,
            keys.DOWN: imgui.Key.down_arrow, keys.PAGE_UP: imgui.Key.page_up,
            keys.PAGE_DOWN: imgui.Key.page_down, keys.HOME: imgui.Key.home,
            keys.END: imgui.Key.end, keys.DELETE: imgui.Key.delete, keys.SPACE: imgui.Key.space,
            keys.BACKSPACE: imgui.Key.backspace, keys.ENTER: imgui.Key.enter,
            keys.ESCAPE: imgui.Key.escape,
        }
        self.io.display_size = wnd.size
        self.io.display_framebuffer_scale = wnd.pixel_ratio, wnd.pixel_ratio

    # textures --------------------------------------------------------------------
    def register(self, tex: moderngl.Texture) -> imgui.ImTextureRef:
        """A moderngl texture usable in ``imgui.image``."""
        self.textures[tex.glo] = tex
        return imgui.ImTextureRef(tex.glo)

    def _update_texture(self, t):
        S = imgui.ImTextureStatus
        if t.status == S.want_create:
            px = np.asarray(t.get_pixels_array(), np.uint8)
            tex = self.ctx.texture((t.width, t.height), 4, px.tobytes())
            tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
            self.textures[tex.glo] = tex
            t.set_tex_id(tex.glo)
            t.status = S.ok
        elif t.status == S.want_updates:
            tex = self.textures[t.tex_id]
            px = np.asarray(t.get_pixels_array(), np.uint8).reshape(t.height, t.width, 4)
            for r in t.updates:
                tex.write(np.ascontiguousarray(px[r.y:r.y + r.h, r.x:r.x + r.w]).tobytes(),
                          viewport=(r.x, r.y, r.w, r.h))
            t.status = S.ok
        elif t.status == S.want_destroy:
            tex = self.textures.pop(t.tex_id, None)
            if tex is not None:
                tex.release()
            t.set_tex_id(0)
            t.status = S.destroyed

    # drawing ---------------------------------------------------------------------
    def render(self, draw_data):
        for t in imgui.get_platform_io().textures:
            if t.status != imgui.ImTextureStatus.ok:
                self._update_texture(t)
        io = self.io
        dw, dh = io.display_size
        fbw, fbh = int(dw * io.display_framebuffer_scale[0]), int(dh * io.display_framebuffer_scale[1])
        if fbw == 0 or fbh == 0:
            return
        self.prog["ProjMtx"].value = (2.0 / dw, 0, 0, 0, 0, -2.0 / dh, 0, 0, 0, 0, -1.0, 0,
                                      -1.0, 1.0, 0, 1.0)
        draw_data.scale_clip_rects(imgui.ImVec2(*io.display_framebuffer_scale))
        ctx = self.ctx
        ctx.viewport = (0, 0, fbw, fbh)
        ctx.enable_only(moderngl.BLEND)
        ctx.blend_equation = moderngl.FUNC_ADD
        ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        for cl in draw_data.cmd_lists:
            nv, ni = cl.vtx_buffer.size() * imgui.VERTEX_SIZE, cl.idx_buffer.size() * imgui.INDEX_SIZE
            if nv > self.vbo.size:
                self.vbo.orphan(nv)
            if ni > self.ibo.size:
                self.ibo.orphan(ni)
            self.vbo.write((ctypes.c_byte * nv).from_address(cl.vtx_buffer.data_address()))
            self.ibo.write((ctypes.c_byte * ni).from_address(cl.idx_buffer.data_address()))
            for cmd in cl.cmd_buffer:
                tex = self.textures.get(cmd.tex_ref.get_tex_id())
                if tex is None:
                    continue
                tex.use(0)
                x, y, z, w = cmd.clip_rect
                ctx.scissor = int(x), int(fbh - w), int(z - x), int(w - y)
                self.vao.render(moderngl.TRIANGLES, vertices=cmd.elem_count,
                                first=cmd.idx_offset)
        ctx.scissor = None
        ctx.disable(moderngl.BLEND)

    def shutdown(self):
        for t in imgui.get_platform_io().textures:
            if t.status != imgui.ImTextureStatus.destroyed:
                t.status = imgui.ImTextureStatus.want_destroy
                self._update_texture(t)
        for o in (self.vao, self.vbo, self.ibo, self.prog):
            o.release()
