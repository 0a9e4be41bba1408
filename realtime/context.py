"""The OpenGL context, shader loading and small GPU helpers shared by every pass.

Headless through EGL (Mesa llvmpipe here, any GPU driver unchanged): OpenGL 4.3 core is
required (compute shaders, SSBOs, float render targets). ``LP_NUM_THREADS`` (llvmpipe's
rasterizer threads) must be set before the context exists: ``create`` sets it to the core count
unless the user did.

GLSL lives in ``realtime/shaders`` as files; ``#include "name.glsl"`` lines are expanded here
(one level deep is all the shaders use) so that the model's GLSL twins are written once.
"""
from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np

SHADERS = Path(__file__).with_name("shaders")
_INCLUDE = re.compile(r'^\s*#include\s+"([^"]+)"\s*$', re.M)
_CTX = None


def create(require: int = 430):
    """The process-wide standalone context (created once; EGL first, then the default)."""
    global _CTX
    if _CTX is None:
        os.environ.setdefault("LP_NUM_THREADS", str(os.cpu_count() or 1))
        import moderngl
        try:
            _CTX = moderngl.create_standalone_context(backend="egl", require=require)
        except Exception:  # noqa: BLE001 - no EGL: a desktop context (a real GPU's driver)
            _CTX = moderngl.create_standalone_context(require=require)
    return _CTX


def device_name(ctx) -> str:
    return f"{ctx.info['GL_RENDERER']} ({ctx.info['GL_VERSION']})"


def source(name: str, defines: dict | None = None) -> str:
    """Shader text of ``shaders/name`` with includes expanded and ``#define``s after #version:
    the constants shared with the model (``mi_shellnoise.layout.glsl_defines``), then
    ``defines``."""
    from mi_shellnoise import layout
    text = (SHADERS / name).read_text()
    text = _INCLUDE.sub(lambda m: (SHADERS / m.group(1)).read_text(), text)
    head, _, rest = text.partition("\n")
    defs = "".join(f"#define {k} {v}\n" for k, v in {**layout.glsl_defines(),
                                                       **(defines or {})}.items())
    return f"{head}\n{defs}#line 2\n{rest}"


def program(ctx, vert: str, frag: str, defines=None):
    return ctx.program(vertex_shader=source(vert, defines), fragment_shader=source(frag, defines))


def compute(ctx, name: str, defines=None):
    return ctx.compute_shader(source(name, defines))


def set_uniforms(prog, values: dict):
    """Set the uniforms the program has (the compiler drops unused ones: skip those)."""
    for k, v in values.items():
        if k in prog:
            u = prog[k]
            if isinstance(v, np.ndarray):
                u.write(np.ascontiguousarray(v, dtype=v.dtype).tobytes())
            else:
                u.value = v


def dispatch(cs, n: int, local: int = 64):
    """Run a compute shader over n items: 2D grid of groups when n/local exceeds 65535."""
    groups = max(1, -(-n // local))
    gx = min(groups, 65535)
    gy = -(-groups // gx)
    if "n_items" in cs:
        cs["n_items"].value = int(n)
    if "groups_x" in cs:
        cs["groups_x"].value = int(gx)
    cs.run(gx, gy, 1)


def read_rgba(tex) -> np.ndarray:
    """A float RGBA texture as (H, W, 4) float32, top row first (GL reads bottom row first)."""
    w, h = tex.size
    a = np.frombuffer(tex.read(), np.float32).reshape(h, w, tex.components)
    return a[::-1].copy()


class Timer:
    """GPU time of a pass (timer query) and wall time around ``ctx.finish()``.

    On llvmpipe the query omits API-thread work and wraps at 4.295 s: wall time is the figure to
    trust there; on a GPU the query is the pass's own time.
    """

    def __init__(self, ctx):
        self.ctx = ctx
        self.passes: dict[str, dict] = {}

    def run(self, name: str, fn, samples: bool = False):
        q = self.ctx.query(time=True, samples=samples)
        self.ctx.finish()
        t0 = time.perf_counter()
        with q:
            out = fn()
        self.ctx.finish()
        wall = time.perf_counter() - t0
        gpu = q.elapsed * 1e-6
        # a query longer than the finish()-bracketed wall time is invalid (llvmpipe's wraps)
        rec = {"gpu_ms": gpu if gpu <= wall * 1e3 * 1.1 + 1.0 else None, "wall_ms": wall * 1e3}
        if samples:
            rec["fragments"] = int(q.samples)
        self.passes[name] = rec
        return out

    def cpu(self, name: str, fn):
        t0 = time.perf_counter()
        out = fn()
        self.passes[name] = {"gpu_ms": 0.0, "wall_ms": (time.perf_counter() - t0) * 1e3}
        return out
