"""``instancing``: opaque kernels with a depth test (paper Fig. 4 left).

Every kernel is drawn as an opaque shape: the union of its Gaussians' ellipses of the same
coverage (default: each ellipse's area is the Gaussian's opacity integral 2 pi P ein_rc(tau0)
seen from the camera, in the pixel-filtered metric, common.glsl cover_radius2; pixel-centre
samples then see each kernel's coverage in expectation) or of Mahalanobis radius ``radius``
(the old default 1: the 1-sigma ellipsoids, whatever the mass), each pixel showing the colour of the Gaussian the ray passes closest to (in sigmas), depth-tested at
that Gaussian's depth along the ray (log depth, relative resolution 1.6e-6). No transparency, aliases by design: the speed baseline.
"""
from __future__ import annotations

import numpy as np

from . import context
from .renderer import filter_uniforms


def closest_pass(r, timer, alpha_cut=0.0, ns=0, lowpass=None, name="closest", shape_r=0.0,
                 footprint="box"):
    """Depth-tested pass: (colour, id, depth) targets; id = kernel + 1, 0 where none."""
    import moderngl
    ctx = r.ctx
    colour, ids, depth = r.target("opaque"), r.target("id", 1, "i4"), r.target("depth", dtype="depth")
    fbo = ctx.framebuffer(color_attachments=[colour, ids], depth_attachment=depth)
    prog = r.program("splat.vert", "closest.frag")
    u = r.uniforms(ns, **filter_uniforms(lowpass, footprint))
    u.update(alpha_cut=float(alpha_cut), shape_r=float(shape_r), cover_shape=shape_r < 0)
    context.set_uniforms(prog, u)

    def draw():
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.disable(moderngl.BLEND)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.depth_func = "<"
        r.draw_splats(prog)
        ctx.disable(moderngl.DEPTH_TEST)

    timer.run(name, draw, samples=True)
    fbo.release()
    return colour, ids


def render(r, timer, radius=None, ns=0, lowpass=None, footprint="box"):
    if radius is not None and not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius}")
    colour, _ = closest_pass(r, timer, 0.0, ns, lowpass, "instancing",
                             shape_r=-1.0 if radius is None else radius, footprint=footprint)
    img = r.readback(timer, colour)
    img[..., :3] += np.asarray(r.background, np.float32) * (1.0 - img[..., 3:])
    return img
