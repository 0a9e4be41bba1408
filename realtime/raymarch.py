"""``raymarch``: per-pixel ray marching through cells (paper Eq. 7-9) with the exact closed
forms, ``step`` controlled (default h / 16: h the shell's cell size, or the grid's cell for
explicit Gaussians).

Each pixel's ray is cut into bins of one ``step``; a bin's optical depth is the exact integral of
the Gaussians that reach it (the erf of the closed form over the bin: a sheet thinner than a bin
counts whole, it is never stepped over), its colour their optical-depth-weighted mean, and the
bins are composited front to back (shaders/raymarch.comp). The Gaussians are filtered by the
pixel footprint the splatting methods use (``footprint``, default the pixel's box: the mass and
moment factors of footprint.comp and the box's shape below 0.7 px, renderer.filter_uniforms), so
one ray per pixel integrates each kernel over the pixel; the step only sets how finely the
kernels are ordered along the ray (exact between bins, not inside one).

The cells are a uniform grid over the content (side ``c``: the ShellNoise's h, or twice the
median filtered Gaussian reach for explicit sets, coarsened to at most ``MAX_CELLS`` cells and
``MAX_ENTRIES`` list entries) with, per cell, the list of Gaussians whose filtered support,
grown by half a step (a bin reaches that far out of the cell of its centre), reaches it: CSR
lists built by ``mi_shellnoise.candidates`` (shared with the Dr.Jit grid) from the Gaussian
records and their footprint factors (read back from the GPU), rebuilt when the content, the
camera, the filter or the step changes. The march stops where the ray leaves the grid or its
transmittance is at most ``t_stop`` (bias at most t_stop x the radiance behind).

No ray is cut short: the march is resumable and dispatched in passes of at most ``BUDGET``
loop iterations (one iteration: one Gaussian of a segment's list, one compositing, or one empty
cell skipped) until every ray is done. A ray needs at most ``(n_bins + 1) (max_list + 1)``
iterations (n_bins: the grid's diagonal / step), which bounds the number of passes (a cell
list longer than a pass, e.g. a million kernels in one cell, splits segments across passes:
then every pass spends its whole budget and the bound is that work over the budget); passing
that bound raises (a bug, never a silent cut). llvmpipe stops all loops of a shader invocation
after 65535 iterations in all, without a word: ``BUDGET`` stays under it, and rays a driver
still cuts are counted (``passes["raymarch"]["rays_cut"]``) and resumed, never lost.
"""
from __future__ import annotations

import numpy as np

from mi_shellnoise import candidates

from . import context
from .renderer import filter_uniforms

MAX_CELLS = 1 << 22
MAX_ENTRIES = 1 << 24     # 64 MiB of lists (and about 1.5 GB of numpy temporaries)
BUDGET = 65000            # loop iterations of one pass: under llvmpipe's 65535 per invocation
MAX_SAMPLES = 1 << 23     # samples along one ray: their float32 indices stay exact


class CellGrid:
    """Cell lists of Gaussians of ``mean`` (N, 3), orthonormal frames ``R`` (N, 3, 3) and
    filtered scales ``s`` (N, 3), supports grown by ``pad`` (world length) each way."""

    def __init__(self, ctx, mean, R, s, truncation: float, pad: float, cell: float):
        half = candidates.support_half(R, s, truncation) * (1 + 1e-4) + pad
        # per Gaussian: the squared radius of a sphere holding its filtered support (the
        # shader's cheap reject before it reads the whole record)
        r2 = (truncation * s.max(1, initial=0.0)) ** 2 * (1 + 1e-4)
        bound = np.stack([np.zeros(len(r2)), r2], 1)
        self.pad = ctx.buffer(bound.astype(np.float32).tobytes() or b"\0" * 8)
        n_g = len(mean)
        if n_g > MAX_ENTRIES:     # every Gaussian takes one entry at least: no cell side fits
            raise ValueError(f"raymarch: {n_g:,} Gaussians exceed its cell lists' budget of "
                             f"{MAX_ENTRIES:,} entries (use sorted or oit for this many)")
        if n_g == 0:
            mean, half = np.zeros((1, 3)), np.zeros((1, 3))
        box_lo, box_hi = mean - half, mean + half
        lo, hi = box_lo.min(0), box_hi.max(0)
        size = np.maximum(hi - lo, 1e-9)
        # cell side: the shell's h (explicit sets: twice the median reach), coarsened until the
        # lists hold at most MAX_ENTRIES entries (a strong filter at a low resolution makes
        # every reach large: the fur bunny at 64x64 would need 800M entries at h)
        c = max(float(cell), float(np.prod(size) / MAX_CELLS) ** (1 / 3),
                float(size.max()) / 1024, 1e-9)
        while True:
            lo, dims = candidates.lattice(box_lo, box_hi, c)
            a, b = candidates.cell_ranges(box_lo[:n_g], box_hi[:n_g], lo, c, dims)
            n = candidates.entries(a, b)
            if n.sum() <= MAX_ENTRIES:
                break
            c *= 1.5
        start, items = candidates.dense_lists(*candidates.pairs(a, b), dims)
        self.entries = ctx.buffer(items.tobytes() or b"\0" * 4)
        self.start = ctx.buffer(start.tobytes())
        self.lo, self.c, self.dims = lo, c, dims
        self.n_entries = int(n.sum())
        self.max_list = int(np.diff(start).max()) if len(start) > 1 else 0
        self.reach = float(truncation * s.max(initial=0.0))     # the largest filtered support
        self.key = None

    def memory(self) -> dict:
        return {"grid:cell_start": self.start.size, "grid:entries": self.entries.size,
                "grid:pad": self.pad.size}

    def release(self):
        for b in (self.start, self.entries, self.pad):
            b.release()


def filter_sigma(r, lowpass, means) -> np.ndarray:
    """The pixel filter's sigma at each Gaussian's depth (shaders/common.glsl filter_sigma);
    means in the renderer's GPU frame."""
    cam = r.camera
    z = np.maximum((means - r.eye) @ cam.basis()[2], 0.0)
    return np.sqrt(lowpass) * 2 * z * np.tan(np.radians(cam.fov_y_deg) / 2) / cam.height


def filtered(r, filt):
    """(means, frames, filtered scales) of the Gaussians, float64: common.glsl filtered_scale
    with the footprint pass's moment factors (read back) when the filter has them."""
    rec = (r.generator.read_gaussians() if r.generator is not None
           else np.frombuffer(r.gauss_buffer.read(), np.float32)[:r.n_gaussians * 20])
    rec = rec.reshape(-1, 5, 4).astype(np.float64)
    mean, s = rec[:, 0, :3], rec[:, 1:4, 3]
    R = np.stack([rec[:, i, :3] for i in (1, 2, 3)], -1)            # columns
    k0 = k1 = np.ones(len(rec))
    if filt["footprint"] and "footprints" in r.buffers:
        fp = np.frombuffer(r.buffers["footprints"].read(), np.float32)[:4 * len(rec)]
        fp = fp.reshape(-1, 4).astype(np.float64)
        k0, k1 = fp[:, 1], np.maximum(fp[:, 2], 1e-30)
    sg = filter_sigma(r, filt["lowpass"], mean)
    sf = np.sqrt((k0[:, None] * s ** 2 + sg[:, None] ** 2) / k1[:, None])
    return mean, R, np.maximum(sf, 1e-7 * sf.max(1, initial=0.0)[:, None])


def base_cell(r, R, sf) -> float:
    """The grid's cell side before coarsening: the shell's h, or twice the median reach."""
    if r.generator is not None:
        return float(r.generator.h)
    return 2.0 * float(np.median(candidates.support_half(R, sf, r.truncation).max(1))) \
        if len(sf) else 1.0


def grid(r, timer, filt, step, step_rel):
    """The cell lists for this frame's camera, filter and step (cached on the renderer);
    returns (grid, step): the step in world units (``step``, else ``step_rel`` x the base cell)."""
    cam = r.camera
    key = (id(r.gauss_buffer), r.n_gaussians, tuple(map(float, cam.origin)),
           tuple(map(float, cam.target)), tuple(map(float, cam.up)), float(cam.fov_y_deg),
           tuple(cam.resolution), tuple(sorted(filt.items())), step, step_rel,
           tuple(map(float, r.anchor)))
    if r.grid is None or r.grid.key != key:
        if r.grid is not None:
            r.grid.release()

        def build():
            mean, R, sf = filtered(r, filt)
            c = base_cell(r, R, sf)
            st = float(step) if step else step_rel * c
            if not (np.isfinite(st) and st > 0):
                raise ValueError(f"step must be a positive number, got {step}")
            if r.generator is None:    # explicit sets: a cell spans a median list's support
                c = (1.0001 * c + st) * (1 + 1e-6)          # as grown below (CellGrid)
            g = CellGrid(r.ctx, mean, R, sf, r.truncation, 0.5 * st, c)
            g.step = st
            return g

        r.grid = timer.cpu("grid_build", build)
        r.grid.key = key
    return r.grid, r.grid.step


def render(r, timer, step=None, lowpass=None, t_stop=1e-4, step_rel=None, footprint="box"):
    """``step``: world units; else ``step_rel`` x h (h: the shell's cell size, or the grid's
    base cell for explicit Gaussians; default 1/16). ``lowpass``, ``footprint``: the pixel
    filter (renderer.filter_uniforms, as the splatting methods)."""
    filt = filter_uniforms(lowpass, footprint)
    rel = 1 / 16 if step_rel is None else float(step_rel)
    if not (np.isfinite(rel) and rel > 0):
        raise ValueError(f"step_rel must be a positive number, got {step_rel}")
    if step is not None and not (np.isfinite(step) and step > 0):
        raise ValueError(f"step must be a positive number, got {step}")
    if not (np.isfinite(t_stop) and 0 <= t_stop < 1):
        raise ValueError(f"t_stop must be in [0, 1), got {t_stop}")
    if step is not None:               # refused before anything is built (the grid holds
        lo, hi = r.bounds              # the content's box: its diagonal is at least this)
        n_min = float(np.linalg.norm(np.asarray(hi) - np.asarray(lo))) / float(step)
        if n_min > MAX_SAMPLES:
            raise ValueError(f"step {float(step):g} is too small for the grid: a ray would take "
                             f"{n_min:.3g} bins (at most {MAX_SAMPLES}, float32 indices)")
    prog = r.program("raymarch.comp")
    context.set_uniforms(prog, r.uniforms(0, **filt))
    r.footprint_pass(prog)              # the filter's factors, which the lists are built from
    g, step = grid(r, timer, filt, step, rel)
    n_samples = float(np.linalg.norm(g.dims * g.c)) / step + 2    # bins a ray can hold
    if n_samples > MAX_SAMPLES:
        raise ValueError(f"step {step:g} is too small for the grid: a ray would take "
                         f"{n_samples:.3g} bins (at most {MAX_SAMPLES}, float32 indices)")
    # one segment (1 to 8 samples of a cell) costs at most max_list + 1 iterations, a ray has
    # at most n_samples segments: the work of a ray, and so the passes, are bounded
    seg_cost = g.max_list + 1
    work = n_samples * seg_cost + 1
    ctx = r.ctx
    cam = r.camera
    acc, pos = r.target("rm_acc"), r.target("rm_pos", 4, "u4")
    counts = ctx.buffer(reserve=16)
    bufs = [counts]
    context.set_uniforms(prog, dict(grid_lo=tuple(g.lo), grid_c=g.c,
                                    grid_dims=tuple(int(x) for x in g.dims), step_len=step,
                                    t_stop=float(t_stop), budget=BUDGET, reach=g.reach))
    stats = {"passes": 0, "rays_cut": 0, "budget": BUDGET, "step": step}

    def partial_buffer():       # a segment's partial sums: 8 vec4 per pixel
        bufs.append(ctx.buffer(reserve=cam.width * cam.height * 8 * 16))
        return bufs[-1]

    def march():
        r.footprint_pass(prog)          # binds the factors (computed above, cached)
        r.bind_box_table(prog)
        r.gauss_buffer.bind_to_storage_buffer(0)
        g.start.bind_to_storage_buffer(8)
        g.entries.bind_to_storage_buffer(9)
        g.pad.bind_to_storage_buffer(10)
        counts.bind_to_storage_buffer(11)
        acc.bind_to_image(0, read=True, write=True)
        pos.bind_to_image(1, read=True, write=True)
        per_pass = BUDGET        # iterations a pass gives every unfinished ray
        split = seg_cost > per_pass
        (partial_buffer() if split else r._dummy).bind_to_storage_buffer(12)
        while True:
            counts.write(np.array([0, 0, 0xFFFFFFFF, 0], np.uint32).tobytes())
            prog["first"].value = int(stats["passes"] == 0)
            if "split" in prog:
                prog["split"].value = int(split)
            prog.run(-(-cam.width // 8), -(-cam.height // 8), 1)
            ctx.memory_barrier()
            stats["passes"] += 1
            left, cut, cut_min, _ = (int(x) for x in np.frombuffer(counts.read(), np.uint32))
            stats["split"] = split
            if left == 0:
                return
            if cut:              # a driver loop limit under BUDGET: less per pass
                stats["rays_cut"] += cut
                if cut_min == 0:
                    raise RuntimeError("raymarch: the OpenGL driver stops shader loops before "
                                       "their first iteration; this driver cannot ray-march")
                per_pass = min(per_pass, cut_min)
                if seg_cost > per_pass and not split:
                    split = True
                    partial_buffer().bind_to_storage_buffer(12)
            # unsplit, a pass completes at least one segment and uses all but the last
            # segment's share of its budget; split (a list longer than a pass: a million
            # kernels in one cell), a segment spans passes and a pass uses its whole budget
            if split:
                bound = np.ceil(work / per_pass) + 1
            else:
                useful = per_pass - seg_cost
                bound = min(n_samples, np.ceil(work / useful) if useful > 0 else n_samples) + 1
            if stats["passes"] > bound:
                raise RuntimeError(f"raymarch: {left} rays unfinished after {stats['passes']} "
                                   f"passes, more than the bound {int(bound)} ({work:.3g} "
                                   f"iterations per ray at most, {per_pass} per pass): a bug")

    timer.run("raymarch", march)
    timer.passes["raymarch"].update(stats)
    if r.work is not None:               # Renderer.count_work: the loop iterations of every ray
        it = np.frombuffer(pos.read(), np.uint32).reshape(-1, 4)[:, 3]
        r.work.march_iterations += int(it.sum(dtype=np.uint64))
    for b in bufs:
        b.release()
    a = r.readback(timer, acc)          # box-averaged when supersampled (linear below)
    img = np.empty_like(a)
    img[..., :3] = a[..., :3] + a[..., 3:] * np.asarray(r.background, np.float32)
    img[..., 3] = 1.0 - a[..., 3]
    return img
