"""``oit``: EWA splatting with weighted blended order-independent transparency (paper Eq. 10-12).

Per kernel and pixel, ``kernel_eval`` (shaders/common.glsl) gives colour and opacity from the
analytic optical depth (``ns=0``) or Eq. 10's ``ns`` samples; kernels are accumulated unsorted
with a depth weight T(p_j) (``weight``: 0 = constant, 7/8/9/10 = McGuire-Bavoil 2013 Eq. 7-10)
and resolved as L = (sum C w / sum alpha w)(1 - R) + R L_bg. The revealage R = prod(1 - alpha_j)
is exact and order independent (a float32 sum of optical depths); only the colour mix is
approximate. Targets are RGBA32F: at most 3e3 * 1e4 per fragment, no fp16 overflow.
"""
from __future__ import annotations

from . import context
from .renderer import filter_uniforms

WEIGHTS = (0, 7, 8, 9, 10)


def accumulate(r, timer, ns=0, lowpass=None, weight=7, depth_unit=1.0, skip=None,
               footprint="box"):
    """The accumulation pass into (accum, aux) targets; ``skip``: hybrid's closest-id texture."""
    import moderngl
    if weight not in WEIGHTS:
        raise ValueError(f"weight must be one of {WEIGHTS}, got {weight}")
    ctx = r.ctx
    accum, aux = r.target("accum"), r.target("aux")
    fbo = ctx.framebuffer(color_attachments=[accum, aux])
    prog = r.program("splat.vert", "oit.frag")
    near, far = r.depth_range()
    u = r.uniforms(ns, **filter_uniforms(lowpass, footprint))
    u.update(weight_fn=int(weight), depth_unit=float(depth_unit), near=near, far=far,
             use_skip=skip is not None, closest_id=0)
    context.set_uniforms(prog, u)

    def draw():
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0)
        (skip or r.target("id", 1, "i4")).use(location=0)
        ctx.enable(moderngl.BLEND)
        ctx.disable(moderngl.DEPTH_TEST)
        ctx.blend_func = moderngl.ONE, moderngl.ONE
        ctx.blend_equation = moderngl.FUNC_ADD
        r.draw_splats(prog)
        ctx.disable(moderngl.BLEND)

    timer.run("oit_accumulate", draw, samples=True)
    fbo.release()
    return accum, aux


def composite(r, timer, accum, aux, closest=None, ns=0, lowpass=None, footprint="box"):
    """Resolve pass (and Eq. 13 when ``closest`` is given); returns the image."""
    ctx = r.ctx
    out = r.target("colour")
    fbo = ctx.framebuffer(color_attachments=[out])
    prog = r.program("fullscreen.vert", "oit_composite.frag")
    u = r.uniforms(ns, **filter_uniforms(lowpass, footprint))
    u.update(hybrid=closest is not None, accum_tex=0, aux_tex=1, closest_id=2)
    context.set_uniforms(prog, u)

    def draw():
        fbo.use()
        accum.use(location=0)
        aux.use(location=1)
        (closest or r.target("id", 1, "i4")).use(location=2)
        r.draw_fullscreen(prog)

    timer.run("composite", draw)
    fbo.release()
    return r.readback(timer, out)


def r_lowpass(lowpass):
    """raymarch's filter variance (its own default, renderer.LOWPASS)."""
    from .renderer import LOWPASS
    return LOWPASS if lowpass is None else float(lowpass)


def render(r, timer, ns=0, lowpass=None, weight=7, depth_unit=1.0, footprint="box"):
    accum, aux = accumulate(r, timer, ns, lowpass, weight, depth_unit, footprint=footprint)
    return composite(r, timer, accum, aux, None, ns, lowpass, footprint)
