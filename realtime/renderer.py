"""``Renderer``: one scene's kernels on the GPU, rendered by any realtime method.

    r = Renderer(gaussian_set_or_shell_noise, camera, background=(0, 0, 0))
    img = r.render("oit", weight=7)          # float32 (H, W, 4), top row first
    r.last_stats                             # per-pass GPU/wall ms, kernels, fragments
    r.count_work("oit", weight=7)            # the work a frame does (Work), counted, not timed
    r.set_camera(cam); r.update_kernel(k); r.update_fields(fields)   # GPU regeneration only

Image: rgb = radiance with the background composited, a = 1 - transmittance. Methods (names
are the CLI's ``--method``): ``instancing``, ``oit``, ``hybrid``, ``sorted``, ``raymarch``; each
is a module of this package with ``render(renderer, timer, **knobs) -> image``. Knobs common to
the splatting methods: ``ns`` (0: analytic optical depth per kernel; N: Eq. 10 with N samples),
``footprint`` and ``lowpass`` (the pixel filter, Eq. 4, docs/MODEL.md s10: :func:`filter_uniforms`). Every method takes
``supersample`` = N: rendered at N x N the resolution, box-downsampled on the GPU (the pixel
filter then acts on the sub-pixels, so the two compose into the pixel's box).
Knobs not given take the measured defaults of ``defaults.json`` (``realtime.defaults``: the knee
of each method's error-vs-time front), then the method's own keyword defaults.

Kernels: ``group`` consecutive Gaussians of the Gaussian buffer (binding 0); a ShellNoise's
impulses are generated and expanded on the GPU (``gpu_impulses``), so a field or kernel edit
reruns two compute shaders and uploads no impulse; a GaussianSet is uploaded as is.

Coordinates (camera-relative): the GPU holds every position relative to ``anchor`` (float64,
world units): the point of the content's bounding box nearest the camera (on the shell's cell
lattice for a ShellNoise), and the camera, the lights and the surfaces are moved into that
frame in float64 on the host (``to_local``). A Gaussian at distance rho from the camera is then
stored to float32 within about 2 rho 2^-24, wherever the scene sits. When the camera moves so
far that the anchor's rounding would reach ``ANCHOR_SLACK`` of the finest Gaussian, the next
frame re-anchors (re-uploads, or regenerates on the GPU). ``bounds`` are in the anchor's frame.
"""
from __future__ import annotations

import importlib
import time
from dataclasses import dataclass, replace

import numpy as np

from . import context, defaults, gaussians
from . import footprint as footprint_mod

METHODS = ("instancing", "oit", "hybrid", "sorted", "raymarch")
# the knobs each method's render() takes (every other knob is refused by the command line and
# never sent by the viewer): the one table of them
_SPLAT = frozenset({"ns", "lowpass", "footprint", "supersample"})
METHOD_KNOBS = {"instancing": _SPLAT | {"radius"},
                "oit": _SPLAT | {"weight", "depth_unit"},
                "hybrid": _SPLAT | {"weight", "depth_unit", "alpha_cut"},
                "sorted": _SPLAT | {"sort", "msaa"},
                "raymarch": frozenset({"lowpass", "footprint", "supersample", "step", "step_rel",
                                       "t_stop"})}
_PROGRAMS: dict = {}    # (context, shader files, defines) -> compiled program, shared by renderers
_COUNTERS: dict = {}    # id(program) -> the same vertex stage with count.frag (Work)
_BOX_TABLES: dict = {}  # (context, truncation) -> the box footprint's 3D texture
LOWPASS = 0.3           # px^2: the optical-depth filter uniforms() defaults to (passes that set
                        # no filter of their own); the methods use the pixel's own (filter_uniforms)
FOOTPRINTS = ("box", "gauss", "depth")         # shaders' footprint = 2, 1, 0
ANCHOR_SLACK = 1e-3     # re-anchor when float32 rounding at the anchor's offset from the camera's
                        # ideal one reaches this fraction of the finest Gaussian's sigma

# accepted ranges of the knobs (lo, hi, integer): beyond them a frame is blank or meaningless
RANGES = {"ns": (0, 256, True), "lowpass": (0.0, 64.0, False), "supersample": (1, 16, True),
          "depth_unit": (1e-9, 1e9, False), "alpha_cut": (0.0, 1.0, False),
          "radius": (1e-3, 6.0, False), "step": (1e-12, 1e9, False), "step_rel": (1e-6, 1e3, False),
          "t_stop": (0.0, 0.5, False)}


def filter_uniforms(lowpass=None, footprint="box") -> dict:
    """The splatting methods' pixel filter (realtime/footprint.py).

    ``footprint``: ``"box"`` (default) the pixel's box, each kernel's opacity integral kept;
    ``"gauss"`` the same with the box's Gaussian approximation; ``"depth"`` the optical depth
    filtered by that Gaussian (classic EWA: right for faint kernels only). ``lowpass``: the
    filter's variance in px^2, default the box's 1/12 (an explicit override: the box is then
    sqrt(12 lowpass) px wide; 0 turns every filter off: pixel-centre point samples)."""
    if footprint not in FOOTPRINTS:
        raise ValueError(f"footprint must be one of {', '.join(FOOTPRINTS)}, got {footprint!r}")
    lp = footprint_mod.PIXEL_VARIANCE if lowpass is None else float(lowpass)
    if not (lp >= 0 and np.isfinite(lp)):
        raise ValueError(f"lowpass must be a finite variance >= 0 (px^2), got {lowpass}")
    return {"lowpass": lp, "footprint": 2 - FOOTPRINTS.index(footprint) if lp > 0 else 0}


@dataclass
class Work:
    """What one frame did, counted (``Renderer.count_work``), in units that do not depend on
    the device: GL's rasterization rules fix which pixels a quad covers, so the same frame
    rasterizes the same fragments on any conformant driver (up to the edge pixels of
    float32 vertex positions).

    ``fragments``: fragments rasterized by the splat draws (each shades one kernel, all its
    ``group`` Gaussians), whatever the depth test or a discard then does with them;
    ``pixel_fragments``: those of the full-screen passes (composite, resolve, downsample);
    ``splats``: kernel quads drawn (4 vertices each, every vertex projecting the kernel's
    Gaussians); ``footprints``: kernels whose pixel footprint was solved (a per-kernel
    pre-pass); ``sort_keys``: kernels ordered for a sorted draw; ``march_iterations``: the
    ray-march loop's iterations (one Gaussian of a cell's list for up to 8 samples, a
    segment composited, or an empty cell skipped); ``readback_bytes``: bytes read back to the
    host (the image). ``group``: Gaussians per kernel."""

    group: int = 1
    fragments: int = 0
    pixel_fragments: int = 0
    splats: int = 0
    footprints: int = 0
    sort_keys: int = 0
    march_iterations: int = 0
    readback_bytes: int = 0

    @property
    def gaussian_evaluations(self) -> int:
        """The one-number cost: Gaussians evaluated at a ray (fragments x group, march
        iterations) or projected (4 vertices x group per splat, group per footprint)."""
        return (self.group * (self.fragments + 4 * self.splats + self.footprints)
                + self.march_iterations)

    def as_dict(self) -> dict:
        return {**{k: int(v) for k, v in vars(self).items()},
                "gaussian_evaluations": int(self.gaussian_evaluations)}


class _CountingTimer(context.Timer):
    """A counting frame's timer: no samples query of its own (the splat and full-screen
    draws count in theirs; GL allows one occlusion query at a time)."""

    def run(self, name, fn, samples=False):
        return super().run(name, fn, samples=False)


class Renderer:
    def __init__(self, source, camera, background=(0.0, 0.0, 0.0), ctx=None, shot=None,
                 **lighting):
        self.ctx = ctx or context.create()
        self.camera = camera
        self.background = tuple(float(x) for x in background)
        self.scene_background = self.background
        self.lighting = None            # realtime.lighting.Lighting of a lit shot
        self.lit = False                # the Gaussian buffer of this frame is the lit copy
        self._clip = False              # noise rays stop at the surfaces (lighting)
        self._targets: dict = {}
        self.buffers: dict = {}         # name -> moderngl.Buffer (memory report)
        self.noise = None
        self.generator = None
        self.grid = None                # raymarch's cell lists (built on first use)
        self.last_stats: dict = {}
        self._native = camera           # the output's camera while a supersampled frame renders
        self._cpu_downsample = False    # a lit supersampled frame: readback keeps the sub-pixels
        self._dummy = self.ctx.buffer(reserve=16)
        self._frame = 0                 # frames rendered: the footprint pre-pass's cache key
        self._fp_key = {}
        self.anchor = np.zeros(3)       # world position of the GPU's coordinate origin
        self._gs = None                 # the float64 GaussianSet uploaded (re-anchoring)
        self._world_bounds = (np.zeros(3), np.zeros(3))
        self._feature = 1.0             # the finest Gaussian's scale (re-anchoring)
        self.work = None                # a Work while count_work renders a frame
        self._count_targets: dict = {}  # viewport extent -> count_work's masked target
        if getattr(source, "explicit", None) is not None:       # explicit shell: its Gaussians
            self.set_gaussians(source.explicit)
        elif getattr(source, "cells", None) is not None:        # ShellNoise: GPU generation
            self.set_noise(source)
        else:
            self.set_gaussians(source)
        if shot is not None:
            self.set_shot(shot, **lighting)

    def set_shot(self, scene, layers=16, size=None, shadows=True, deep=True, env_shadows=None,
                 multiple=True):
        """Light the noise with a scene's lights, environment and surfaces (lighting.py);
        a scene with none of them renders unlit, exactly as without a shot. ``multiple``: the
        dual scattering approximation of multiple scattering (off: single scattering)."""
        from mi_shellnoise import guests
        from .lighting import Lighting
        from .lighting import ENV_SHADOWS
        guests.refuse(scene, "the realtime renderer")   # one noise: never a part of the shot
        lt = Lighting(scene, layers=layers, size=size, shadows=shadows, deep=deep,
                      env_shadows=ENV_SHADOWS if env_shadows is None else env_shadows,
                      multiple=multiple)
        self.lighting = lt if lt.active else None

    # ------------------------------------------------------------------ content
    def set_gaussians(self, gs):
        """Upload an explicit GaussianSet (the explicit-impulse and fallback path)."""
        self.noise, self.generator = None, None
        self._gs = gs
        self.group = gaussians.group_size(gs)
        self.truncation = float(gs.truncation)
        self.n_gaussians = len(gs)
        if len(gs):
            rad = self.truncation * np.linalg.norm(gs.frame * gs.scale[:, None, :], axis=1).max(1)
            self._world_bounds = (np.min(gs.mean - rad[:, None], 0), np.max(gs.mean + rad[:, None], 0))
            big = gs.scale.max(1)
            self._feature = float(np.quantile(big[big > 0], 0.1)) if np.any(big > 0) else 1.0
        else:
            self._world_bounds = (np.zeros(3), np.zeros(3))
        self._upload(self.ideal_anchor())

    def _upload(self, anchor):
        """The explicit set's records relative to ``anchor`` (float64 subtraction, then float32)."""
        self.anchor = np.asarray(anchor, np.float64)
        rec = gaussians.pack(self._gs, self.anchor)
        self._set_buffer("gaussians", rec.tobytes() if len(rec) else np.zeros(20, np.float32).tobytes())
        lo, hi = self._world_bounds
        self.bounds = (lo - self.anchor, hi - self.anchor)
        self.grid = None
        self._fp_key = {}

    def ideal_anchor(self) -> np.ndarray:
        """The point of the content's bounding box nearest the camera (world, float64)."""
        return np.clip(np.asarray(self.camera.origin, np.float64), *self._world_bounds)

    def _reanchor(self):
        """Re-anchor when the camera has moved so far from the anchor that float32 rounding
        there reaches ANCHOR_SLACK of the finest Gaussian (renderer docstring)."""
        ideal = self.ideal_anchor()
        if np.max(np.abs(ideal - self.anchor)) * 2.0 ** -23 <= ANCHOR_SLACK * self._feature:
            return
        if self.generator is not None:
            self.generator.set_anchor(ideal)
            self._regenerate()
        elif self._gs is not None:
            self._upload(ideal)

    def set_noise(self, noise):
        """Generate a ShellNoise's impulses and Gaussians on the GPU (compute shaders)."""
        from .gpu_impulses import Generator
        self.noise, self._gs = noise, None
        self.generator = Generator(self.ctx, noise, anchor=self.camera.origin)
        self._world_bounds = self.generator.world_bounds
        self._feature = self.generator.feature
        self._regenerate()

    def update_fields(self, fields=None):
        """Re-run GPU generation after a field edit (per-cell arrays re-uploaded, no impulses)."""
        if fields is not None:
            self.noise.fields.update(fields)
        self.generator.upload_cells(self.noise)
        self._world_bounds = self.generator.world_bounds
        self._feature = self.generator.feature
        self._regenerate()

    def update_kernel(self, kernel):
        """Re-expand impulses into Gaussians on the GPU after a kernel edit."""
        self.noise.kernel = kernel
        self.generator.set_kernel(kernel)
        self._regenerate(impulses=False)

    def _regenerate(self, impulses=True):
        g = self.generator
        t0 = time.perf_counter()
        if impulses:
            g.run_impulses()
        g.run_expand()
        self.ctx.finish()
        self.generate_ms = (time.perf_counter() - t0) * 1e3
        self.buffers.update(g.buffers())
        self.group = g.group
        self.truncation = g.truncation
        self.n_gaussians = g.n_gaussians
        self.anchor = g.anchor
        self.bounds = g.bounds
        self.grid = None
        self._fp_key = {}             # the Gaussians changed in place: footprints again

    def _set_buffer(self, name, data):
        old = self.buffers.pop(name, None)
        if old is not None:
            old.release()
        self.buffers[name] = self.ctx.buffer(data)

    @property
    def gauss_buffer(self):
        return self.buffers["gaussians_lit" if self.lit else "gaussians"]

    @property
    def n_kernels(self) -> int:
        return self.n_gaussians // self.group

    def set_camera(self, camera):
        self.camera = camera

    def to_local(self, x) -> np.ndarray:
        """World points (..., 3) in the GPU's frame (relative to ``anchor``), float64."""
        return np.asarray(x, np.float64) - self.anchor

    @property
    def eye(self) -> np.ndarray:
        """The camera's origin in the GPU's frame (float64)."""
        return self.to_local(self.camera.origin)

    # ------------------------------------------------------------------ GPU plumbing
    def program(self, vert, frag=None, defines=None):
        """A compiled program (cached per context), specialised to this kernel size (KG)."""
        defines = {"KG": int(self.group), **(defines or {})}
        key = (id(self.ctx), vert, frag, tuple(sorted(defines.items())))
        if key not in _PROGRAMS:
            _PROGRAMS[key] = (context.compute(self.ctx, vert, defines) if frag is None
                              else context.program(self.ctx, vert, frag, defines))
        return _PROGRAMS[key]

    def target(self, name, components=4, dtype="f4", native=False, samples=0):
        """A render target of the camera's resolution (cached, nearest filtering); ``native``:
        of the output's resolution while a supersampled frame renders; ``samples``: MSAA."""
        cam = self._native if native else self.camera
        size = (cam.width, cam.height)
        key = (name, size)
        if key not in self._targets:
            import moderngl
            if dtype == "depth":
                tex = self.ctx.depth_texture(size)
            else:
                tex = self.ctx.texture(size, components, dtype=dtype, samples=samples)
            if not samples:
                tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self._targets[key] = tex
        return self._targets[key]

    def uniforms(self, ns=0, lowpass=LOWPASS, footprint=0) -> dict:
        cam = self.camera
        r, u, f = cam.basis()
        return {"cam_o": tuple(map(float, self.eye)), "cam_r": tuple(r), "cam_u": tuple(u),
                "cam_f": tuple(f), "cam_tan": float(np.tan(np.radians(cam.fov_y_deg) / 2)),
                "viewport": (float(cam.width), float(cam.height)), "group": int(self.group),
                "rc": self.truncation, "lowpass": float(lowpass), "ns": int(ns),
                "footprint": int(footprint),
                "background": self.background, "use_clip": self._clip,
                "clip_sub": int(getattr(self.lighting, "clip_sub", 1) or 1)}

    def depth_range(self):
        """(near, far) distances of the content's bounding box from the camera."""
        lo, hi = self.bounds
        o = self.eye
        far = float(np.linalg.norm(np.maximum(np.abs(lo - o), np.abs(hi - o))))
        near = float(np.linalg.norm(np.maximum(0, np.maximum(lo - o, o - hi))))
        return max(near, 1e-6 * far, 1e-12), max(far, 1e-12)

    def bind_box_table(self, prog):
        """The pixel box's mass-factor table (footprint.box_table) at texture unit 14, for
        programs that sample it (one 3D texture per context and truncation, built once)."""
        if "box_c" not in prog:
            return
        key = (id(self.ctx), float(self.truncation))
        if key not in _BOX_TABLES:
            import moderngl
            tab = footprint_mod.box_table(float(self.truncation))
            n_s, _, n_t = tab.shape
            tex = self.ctx.texture3d((n_t, n_s, n_s), 1, tab.tobytes(), dtype="f4")
            tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
            tex.repeat_x = tex.repeat_y = tex.repeat_z = False
            _BOX_TABLES[key] = tex
        _BOX_TABLES[key].use(location=14)

    FOOTPRINT_UNIFORMS = ("cam_o", "cam_r", "cam_u", "cam_f", "cam_tan", "viewport", "rc",
                          "lowpass", "footprint", "fp_ortho", "fp_ortho_d", "fp_ortho_sigma")

    def footprint_pass(self, prog, gauss=None, name="footprints"):
        """Each kernel's pixel footprint (common.glsl kernel_footprint: mass and moment factors)
        solved once per kernel by shaders/footprint.comp with ``prog``'s own camera and filter
        uniforms, for ``prog`` to read (fp_ready) instead of solving it at each of a quad's four
        corners (splat.vert) or each pixel (oit_composite.frag). Computed once per frame and
        uniform set (the passes of one frame share it); ``name``: the buffer (a shadow map's
        own, orthographic footprints are kept apart from the camera's)."""
        if "fp_ready" not in prog:
            return
        vals = {k: prog[k].value for k in self.FOOTPRINT_UNIFORMS if k in prog}
        if not vals.get("footprint") or self.n_kernels == 0:
            prog["fp_ready"].value = False
            return
        buf = gauss or self.gauss_buffer
        key = (self._frame, id(buf),
               tuple((k, tuple(v) if isinstance(v, (tuple, list)) else v) for k, v in vals.items()))
        if self._fp_key.get(name) != key:
            size = 16 * max(self.n_gaussians, 1)
            out = self.buffers.get(name)
            if out is None or out.size != size:
                if out is not None:
                    out.release()
                out = self.buffers[name] = self.ctx.buffer(reserve=size)
            cs = self.program("footprint.comp")
            context.set_uniforms(cs, vals)
            self.bind_box_table(cs)
            buf.bind_to_storage_buffer(0)
            out.bind_to_storage_buffer(13)
            context.dispatch(cs, self.n_kernels)
            self._fp_key[name] = key
            if self.work is not None:
                self.work.footprints += self.n_kernels
        self.buffers[name].bind_to_storage_buffer(13)
        prog["fp_ready"].value = True

    def draw_splats(self, prog, order=None, gauss=None, fp_name="footprints"):
        """One quad per kernel (splat.vert); ``order``: a buffer of kernel indices; ``fp_name``:
        the footprint buffer (footprint_pass)."""
        import moderngl
        self.footprint_pass(prog, gauss, fp_name)
        self.bind_box_table(prog)
        (gauss or self.gauss_buffer).bind_to_storage_buffer(0)
        (order or self._dummy).bind_to_storage_buffer(1)
        if "use_order" in prog:
            prog["use_order"].value = order is not None
        if self.work is not None:
            self.work.splats += self.n_kernels
            self.work.sort_keys += self.n_kernels if order is not None else 0
            self.work.fragments += self._counted(self._count_program(prog), 4, self.n_kernels,
                                                 moderngl.TRIANGLE_STRIP)
            return
        vao = self.ctx.vertex_array(prog, [])
        vao.render(moderngl.TRIANGLE_STRIP, vertices=4, instances=self.n_kernels)
        vao.release()

    def draw_fullscreen(self, prog):
        import moderngl
        self.footprint_pass(prog)
        self.bind_box_table(prog)
        self.gauss_buffer.bind_to_storage_buffer(0)
        vao = self.ctx.vertex_array(prog, [])
        if self.work is not None:
            q = self.ctx.query(samples=True)
            with q:
                vao.render(moderngl.TRIANGLES, vertices=3)
            self.work.pixel_fragments += int(q.samples)
        else:
            vao.render(moderngl.TRIANGLES, vertices=3)
        vao.release()

    # ------------------------------------------------------------------ counting (Work)
    def count_work(self, method: str, **kw) -> dict:
        """Render one frame of ``method`` (``render``'s arguments) counting its work instead
        of drawing: each splat draw becomes the same quads through the same vertex stage
        into a colour-masked target without depth, under an occlusion query (every fragment
        rasterized counts, whatever the real draw's depth test or discards would keep).
        Returns ``Work.as_dict()``; the frame's image is meaningless and not returned."""
        self.work = Work(group=int(self.group))
        try:
            self.render(method, **kw)
            return self.work.as_dict()
        finally:
            self.work = None

    def _count_program(self, prog):
        """``prog``'s vertex shader (its file and defines) with shaders/count.frag."""
        if id(prog) not in _COUNTERS:
            key = next(k for k, v in _PROGRAMS.items() if v is prog)
            _COUNTERS[id(prog)] = self.program(key[1], "count.frag", dict(key[3]))
        cp = _COUNTERS[id(prog)]
        for name in cp:
            if name in prog and hasattr(cp[name], "write") and hasattr(prog[name], "read"):
                cp[name].write(prog[name].read())
        return cp

    def _counted(self, prog, vertices: int, instances: int, mode) -> int:
        """Fragments rasterized by one draw, into a masked target of the viewport's extent
        (the active framebuffer and viewport restored after)."""
        ctx = self.ctx
        prev, vp = ctx.fbo, tuple(ctx.viewport)
        size = (vp[0] + vp[2], vp[1] + vp[3])
        if size not in self._count_targets:
            self._count_targets[size] = ctx.texture(size, 1, dtype="f1")
        tex = self._count_targets[size]
        fbo = ctx.framebuffer(color_attachments=[tex])
        fbo.color_mask = (False, False, False, False)
        fbo.use()
        ctx.viewport = vp
        vao = ctx.vertex_array(prog, [])
        q = ctx.query(samples=True)
        with q:
            vao.render(mode, vertices=vertices, instances=instances)
        vao.release()
        fbo.release()
        if prev is not None:
            prev.use()
        ctx.viewport = vp
        return int(q.samples)

    # ------------------------------------------------------------------ rendering
    def render(self, method: str, lit: bool = True, supersample: int | None = None,
               measured: bool = True, **knobs) -> np.ndarray:
        """Render one frame: float32 (H, W, 4), top row first; stats in ``last_stats``.
        With a lit shot (``set_shot``) the noise is shaded and composited over the scene's
        surfaces (``lit=False``: the unlit noise alone, as without a shot).

        ``supersample`` = N renders N W x N H pixels (the camera's sub-pixels, each with the
        method's own pixel filter at that size) and box-downsamples them on the GPU (a lit
        shot composites its surfaces per sub-pixel first, then averages on the CPU).
        ``measured=False``: knobs not given take the method's code defaults, not the measured
        table (the validation sweep, which measures that table, renders so)."""
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}: one of {', '.join(METHODS)}")
        mod = importlib.import_module(f"realtime.{method}")
        if supersample is not None:
            knobs["supersample"] = supersample
        if measured:               # the measured defaults, then the caller's knobs
            knobs = defaults.apply(method, mod.render, knobs)
        n = supersample_factor(knobs.pop("supersample", 1), self.camera, self.ctx)
        self._reanchor()
        timer = (context.Timer if self.work is None else _CountingTimer)(self.ctx)
        self._frame += 1
        cam = self._native = self.camera
        if n > 1:
            self.camera = replace(cam, resolution=(cam.width * n, cam.height * n))
        self.ctx.viewport = (0, 0, self.camera.width, self.camera.height)
        t0 = time.perf_counter()
        behind = None
        try:
            if lit and self.lighting is not None:
                behind = self.lighting.prepare(self, timer)
                self._clip, self.background = True, (0.0, 0.0, 0.0)
                self._cpu_downsample = n > 1       # surfaces composite per sub-pixel
            if self.n_kernels == 0:    # e.g. density 0 everywhere: nothing to draw or sort
                H, W = (self.camera.height, self.camera.width) if behind is not None else \
                    (cam.height, cam.width)
                img = np.zeros((H, W, 4), np.float32)
                img[..., :3] = self.background
            else:
                img = mod.render(self, timer, **knobs)
        finally:
            self.lit, self._clip, self.background = False, False, self.scene_background
            self._cpu_downsample = False
            self.camera = cam
            self.ctx.viewport = (0, 0, cam.width, cam.height)
        if behind is not None:         # the noise (over black) over the surfaces
            img[..., :3] += (1.0 - img[..., 3:]) * behind
            if img.shape[0] != cam.height:
                img = img.reshape(cam.height, n, cam.width, n, 4).mean((1, 3), dtype=np.float64)
                img = img.astype(np.float32)
        wall = (time.perf_counter() - t0) * 1e3
        frags = sum(p.get("fragments", 0) for p in timer.passes.values())
        self.last_stats = {"method": method, "kernels": self.n_kernels,
                           "gaussians": self.n_gaussians, "fragments": frags,
                           "resolution": (cam.width, cam.height), "supersample": n,
                           "wall_ms": wall, "passes": timer.passes, "memory": self.memory(),
                           "knobs": dict(knobs, supersample=n) if n > 1 else knobs}
        return img

    def readback(self, timer, tex) -> np.ndarray:
        """A method's final RGBA target as (H, W, 4) float32, top row first, at the native
        resolution: a supersampled target is first box-averaged on the GPU (downsample.frag)."""
        cam = self._native
        n = tex.size[0] // cam.width
        if n > 1 and not self._cpu_downsample:
            out = self.target(f"downsample{tex.components}", native=True)
            fbo = self.ctx.framebuffer(color_attachments=[out])
            prog = self.program("fullscreen.vert", "downsample.frag")
            prog["factor"].value = n

            def draw():
                import moderngl
                fbo.use()
                self.ctx.viewport = (0, 0, cam.width, cam.height)
                self.ctx.disable(moderngl.BLEND)
                tex.use(location=0)
                self.draw_fullscreen(prog)

            timer.run("downsample", draw)
            fbo.release()
            tex = out
        if self.work is not None:
            self.work.readback_bytes += tex.size[0] * tex.size[1] * tex.components * 4
        return timer.run("readback", lambda: context.read_rgba(tex))

    def memory(self) -> dict:
        """Bytes of every GPU buffer and render target this renderer holds."""
        out = {k: b.size for k, b in self.buffers.items()}
        if self.grid is not None:
            out.update(self.grid.memory())
        if self.lighting is not None:
            out.update(self.lighting.memory())
        for (name, size), tex in self._targets.items():
            bpc = {"f4": 4, "i4": 4, "f2": 2, "f1": 1}.get(getattr(tex, "dtype", "f4"), 4)
            out[f"target:{name}"] = size[0] * size[1] * max(tex.components, 1) * bpc * max(
                getattr(tex, "samples", 0), 1)
        return out

    def release(self):
        for b in self.buffers.values():
            b.release()
        for t in [*self._targets.values(), *self._count_targets.values()]:
            t.release()
        if self.grid is not None:
            self.grid.release()
        self.buffers, self._targets, self._count_targets, self.grid = {}, {}, {}, None


MAX_SUPERSAMPLE = 16


def supersample_factor(n, camera, ctx) -> int:
    """``supersample`` checked: an integer 1..16 whose sub-pixel image fits a texture."""
    try:
        ok = int(n) == n and 1 <= int(n) <= MAX_SUPERSAMPLE
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"supersample must be an integer 1 to {MAX_SUPERSAMPLE}, got {n!r}")
    n = int(n)
    big = max(camera.width, camera.height) * n
    lim = int(ctx.info.get("GL_MAX_TEXTURE_SIZE", 16384) or 16384)
    if big > lim:
        raise ValueError(f"supersample {n}: {big} pixels exceed this device's texture size {lim}")
    return n
