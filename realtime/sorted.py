"""``sorted``: back-to-front EWA splatting, the exactness baseline of the splatting family.

Kernels are ordered by the distance of their centre to the camera, far first, and blended
with premultiplied "over" (shaders/sorted.frag). Exact (to float32 and the low-pass filter)
where kernels do not overlap along a ray; overlapping kernels are ordered by centre only.
The keys are computed on the GPU (keys.comp); the sort itself is numpy's argsort on the CPU
(read back 4 bytes per kernel, upload 4): timed separately as ``sort_cpu``.
"""
from __future__ import annotations

import numpy as np

from . import context
from .oit import r_lowpass


def sort_order(r, timer, lowpass=None):
    """GPU keys -> CPU argsort (descending distance) -> order buffer."""
    ctx = r.ctx
    cs = r.program("keys.comp")
    context.set_uniforms(cs, r.uniforms(0, r_lowpass(lowpass)))
    K = r.n_kernels
    if "keys" not in r.buffers or r.buffers["keys"].size < 4 * max(K, 1):
        r._set_buffer("keys", np.zeros(max(K, 1), np.float32).tobytes())
    keys = r.buffers["keys"]

    def run_keys():
        r.gauss_buffer.bind_to_storage_buffer(0)
        keys.bind_to_storage_buffer(2)
        context.dispatch(cs, K)
        ctx.memory_barrier()
        return np.frombuffer(keys.read(4 * K), np.float32)

    k = timer.run("sort_keys", run_keys)
    order = timer.cpu("sort_cpu", lambda: np.argsort(-k, kind="stable").astype(np.uint32))
    if "order" not in r.buffers or r.buffers["order"].size < 4 * max(K, 1):
        r._set_buffer("order", np.zeros(max(K, 1), np.uint32).tobytes())
    timer.run("sort_upload", lambda: r.buffers["order"].write(order.tobytes()))
    return r.buffers["order"]


def render(r, timer, ns=0, lowpass=None):
    import moderngl
    ctx = r.ctx
    order = sort_order(r, timer, lowpass)
    out = r.target("colour")
    fbo = ctx.framebuffer(color_attachments=[out])
    prog = r.program("splat.vert", "sorted.frag")
    context.set_uniforms(prog, r.uniforms(ns, r_lowpass(lowpass)))

    def draw():
        fbo.use()
        fbo.clear(*r.background, 1.0)
        ctx.enable(moderngl.BLEND)
        ctx.disable(moderngl.DEPTH_TEST)
        ctx.blend_func = (moderngl.ONE, moderngl.ONE_MINUS_SRC_ALPHA,
                          moderngl.ZERO, moderngl.ONE_MINUS_SRC_ALPHA)
        ctx.blend_equation = moderngl.FUNC_ADD
        r.draw_splats(prog, order)
        ctx.disable(moderngl.BLEND)

    timer.run("sorted", draw, samples=True)
    fbo.release()
    img = timer.run("readback", lambda: context.read_rgba(out))
    img[..., 3] = 1.0 - img[..., 3]             # alpha channel held the transmittance
    return img
