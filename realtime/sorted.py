"""``sorted``: back-to-front EWA splatting, the exactness baseline of the splatting family.

Kernels are ordered by the distance of their centre to the camera, far first, and blended
with premultiplied "over" (shaders/sorted.frag). Exact (to float32 and the low-pass filter)
where kernels do not overlap along a ray; overlapping kernels are ordered by centre only.
Keys (minus the squared distance) are computed on the GPU (keys.comp); ``sort="gpu"``
sorts them there (bitonic.comp: shared-memory blocks of 1024, then global steps; 66
dispatches for 2^20 kernels), ``sort="cpu"`` reads them back and uses numpy's argsort (4
bytes per kernel each way). Default ``"auto"``: CPU on llvmpipe (where the "GPU" is the same
CPU cores: faster there, docs/REALTIME.md), GPU elsewhere. Timed as ``sort_*`` passes.
"""
from __future__ import annotations

import numpy as np

from . import context
from .renderer import filter_uniforms


def _pow2(n: int) -> int:
    return max(1024, 1 << max(0, int(n - 1).bit_length()))


def sort_order(r, timer, sort="auto"):
    """The order buffer (kernel indices, back to front)."""
    if sort == "auto":
        sort = "cpu" if "llvmpipe" in r.ctx.info["GL_RENDERER"] else "gpu"
    if sort not in ("cpu", "gpu"):
        raise ValueError(f"sort must be auto, cpu or gpu, got {sort!r}")
    K = r.n_kernels
    n = _pow2(K)
    for name in ("keys", "order"):
        if name not in r.buffers or r.buffers[name].size < 4 * n:
            r._set_buffer(name, np.zeros(n, np.uint32).tobytes())
    keys, order = r.buffers["keys"], r.buffers["order"]
    cs = r.program("keys.comp")
    context.set_uniforms(cs, r.uniforms(0))
    cs["n_kernels"].value = K

    def run_keys():
        r.gauss_buffer.bind_to_storage_buffer(0)
        keys.bind_to_storage_buffer(2)
        order.bind_to_storage_buffer(1)
        context.dispatch(cs, n)
        r.ctx.memory_barrier()

    timer.run("sort_keys", run_keys)
    if sort == "cpu":
        k = timer.run("sort_read", lambda: np.frombuffer(keys.read(4 * K), np.float32))
        o = timer.cpu("sort_cpu", lambda: np.argsort(k, kind="stable").astype(np.uint32))
        timer.run("sort_upload", lambda: order.write(o.tobytes()))
    else:
        timer.run("sort_gpu", lambda: bitonic(r, keys, order, n))
    return order


def bitonic(r, keys, vals, n):
    """Sort (keys, vals) in place on the GPU, ascending; n a power of two >= 1024."""
    bs = r.program("bitonic.comp")
    keys.bind_to_storage_buffer(2)
    vals.bind_to_storage_buffer(1)
    blocks = n // 1024

    def go(mode, k=0, j=0, groups=blocks):
        bs["mode"].value = mode
        if "k_stage" in bs:
            bs["k_stage"].value = k
        if "j_step" in bs:
            bs["j_step"].value = j
        gx = min(groups, 65535)
        bs["groups_x"].value = gx
        bs.run(gx, -(-groups // gx), 1)
        r.ctx.memory_barrier()

    go(2)
    k = 2048
    while k <= n:
        j = k // 2
        while j >= 1024:
            go(0, k, j, groups=n // 1024)          # n/2 pairs, 512 per group
            j //= 2
        go(1, k)
        k *= 2


def render(r, timer, ns=0, lowpass=None, sort="auto", footprint="box", msaa=0):
    import moderngl
    if msaa not in (0, 4):
        raise ValueError(f"msaa must be 0 (off) or 4 (sub-pixel coverage masks), got {msaa!r}")
    ctx = r.ctx
    filt = filter_uniforms(lowpass, footprint)
    order = sort_order(r, timer, sort)
    out = r.target("colour_ms", samples=4) if msaa else r.target("colour")
    fbo = ctx.framebuffer(color_attachments=[out])
    prog = r.program("splat.vert", "sorted.frag")
    context.set_uniforms(prog, dict(r.uniforms(ns, **filt), msaa=int(msaa)))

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
    if msaa:
        out = resolve(r, timer, out, msaa)
    img = r.readback(timer, out)
    img[..., 3] = 1.0 - img[..., 3]             # alpha channel held the transmittance
    return img


def resolve(r, timer, ms, samples):
    """The mean of each pixel's MSAA samples (shaders/resolve.frag) into a plain target."""
    out = r.target("colour")
    fbo = r.ctx.framebuffer(color_attachments=[out])
    prog = r.program("fullscreen.vert", "resolve.frag")
    prog["samples"].value = int(samples)

    def draw():
        import moderngl
        fbo.use()
        r.ctx.disable(moderngl.BLEND)
        ms.use(location=0)
        r.draw_fullscreen(prog)

    timer.run("resolve", draw)
    fbo.release()
    return out
