"""``raymarch``: per-pixel ray marching through cells (paper Eq. 7-9), ``step`` controlled
(default h / 16: h the shell's cell size, or the grid's cell for explicit Gaussians).

The cells are a uniform grid over the content (side ``c``: the ShellNoise's h, or twice the
median Gaussian reach for explicit sets, coarsened to at most ``MAX_CELLS`` cells and
``MAX_ENTRIES`` list entries) with, per cell,
the list of Gaussians whose support, dilated by the low-pass sigma at that Gaussian's depth,
reaches it: CSR lists built with numpy from the Gaussian records (read back from the GPU when
it generated them), rebuilt when the content, the camera or the filter changes. shaders/raymarch.frag marches a global lattice of samples ``step`` apart
and stops where the transmittance is below ``t_stop`` (bias at most t_stop x the radiance
behind). Exact in the limit step -> 0 up to the low-pass filter; sheets need step < the
filter's thickness, i.e. a fraction of a pixel's footprint.
"""
from __future__ import annotations

import numpy as np

from . import context, gaussians
from .oit import r_lowpass

MAX_CELLS = 1 << 22
MAX_ENTRIES = 1 << 24     # 64 MiB of lists (and about 1.5 GB of numpy temporaries)


class CellGrid:
    def __init__(self, ctx, records: np.ndarray, truncation: float, pad: np.ndarray, cell=None):
        r = records.reshape(-1, 5, 4).astype(np.float64)
        mean = r[:, 0, :3]
        R = np.stack([r[:, i, :3] for i in (1, 2, 3)], -1)            # columns
        s = np.sqrt(r[:, 1:4, 3] ** 2 + pad[:, None] ** 2)
        ext = truncation * np.sqrt(np.einsum("nij,nj->ni", R ** 2, s ** 2))   # AABB half sides
        self.pad = ctx.buffer(pad.astype(np.float32).tobytes() or b"\0" * 4)
        if len(mean) == 0:
            mean, ext = np.zeros((1, 3)), np.zeros((1, 3))
        lo, hi = (mean - ext).min(0), (mean + ext).max(0)
        size = np.maximum(hi - lo, 1e-9)
        # cell side: the shell's h (explicit sets: twice the median reach), coarsened until the
        # lists hold at most MAX_ENTRIES entries (a strong low-pass at a low resolution makes
        # every reach large: the fur bunny at 64x64 would need 800M entries at h)
        c = float(cell) if cell else 2.0 * float(np.median(ext.max(1)))
        c = max(c, float(np.prod(size) / MAX_CELLS) ** (1 / 3), float(size.max()) / 1024, 1e-9)
        while True:
            dims = np.maximum(np.ceil(size / c).astype(np.int64), 1)
            a = np.clip(np.floor((mean - ext - lo) / c).astype(np.int64), 0, dims - 1)
            b = np.clip(np.floor((mean + ext - lo) / c).astype(np.int64), 0, dims - 1)
            n = np.prod(b - a + 1, axis=1) if len(records) else np.zeros(0, np.int64)
            if n.sum() <= MAX_ENTRIES:
                break
            c *= 1.5
        gid = np.repeat(np.arange(len(n)), n)
        k = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)          # rank within its box
        span = (b - a + 1)[gid]
        ix = a[gid, 0] + k % span[:, 0]
        iy = a[gid, 1] + (k // span[:, 0]) % span[:, 1]
        iz = a[gid, 2] + k // (span[:, 0] * span[:, 1])
        cid = (iz * dims[1] + iy) * dims[0] + ix
        order = np.argsort(cid, kind="stable")
        start = np.zeros(int(np.prod(dims)) + 1, np.uint32)
        np.cumsum(np.bincount(cid, minlength=int(np.prod(dims))), out=start[1:])
        self.entries = ctx.buffer(gid[order].astype(np.uint32).tobytes() or b"\0" * 4)
        self.start = ctx.buffer(start.tobytes())
        self.lo, self.c, self.dims = lo, c, dims
        self.n_entries = int(n.sum())
        self.key = None

    def memory(self) -> dict:
        return {"grid:cell_start": self.start.size, "grid:entries": self.entries.size,
                "grid:pad": self.pad.size}

    def release(self):
        for b in (self.start, self.entries, self.pad):
            b.release()


def filter_sigma(r, lowpass, means) -> np.ndarray:
    """The low-pass sigma at each Gaussian's depth (shaders/common.glsl filter_sigma)."""
    cam = r.camera
    z = np.maximum((means - np.asarray(cam.origin, np.float64)) @ cam.basis()[2], 0.0)
    return np.sqrt(lowpass) * 2 * z * np.tan(np.radians(cam.fov_y_deg) / 2) / cam.height


def grid(r, timer, lowpass):
    cam = r.camera
    key = (id(r.gauss_buffer), r.n_gaussians, tuple(map(float, cam.origin)),
           tuple(map(float, cam.target)), tuple(map(float, cam.up)), float(cam.fov_y_deg),
           tuple(cam.resolution), float(lowpass))
    if r.grid is None or r.grid.key != key:
        if r.grid is not None:
            r.grid.release()

        def build():
            rec = (r.generator.read_gaussians() if r.generator is not None
                   else np.frombuffer(r.gauss_buffer.read(), np.float32)[:r.n_gaussians * 20])
            pad = filter_sigma(r, lowpass, rec.reshape(-1, 5, 4)[:, 0, :3].astype(np.float64))
            cell = r.generator.h if r.generator is not None else None
            return CellGrid(r.ctx, rec, r.truncation, pad, cell)

        r.grid = timer.cpu("grid_build", build)
        r.grid.key = key
    return r.grid


def render(r, timer, step=None, lowpass=None, t_stop=1e-4, max_samples=1 << 14):
    lp = r_lowpass(lowpass)
    g = grid(r, timer, lp)
    h = r.generator.h if r.generator is not None else g.c
    step = float(step) if step else h / 16
    if not step > 0:
        raise ValueError(f"step must be > 0, got {step}")
    ctx = r.ctx
    out = r.target("colour")
    fbo = ctx.framebuffer(color_attachments=[out])
    prog = r.program("fullscreen.vert", "raymarch.frag")
    u = r.uniforms(0, lp)
    u.update(grid_lo=tuple(g.lo), grid_c=g.c, grid_dims=tuple(int(x) for x in g.dims),
             step_len=step, t_stop=float(t_stop), max_samples=int(max_samples))
    context.set_uniforms(prog, u)

    def draw():
        fbo.use()
        g.start.bind_to_storage_buffer(8)
        g.entries.bind_to_storage_buffer(9)
        g.pad.bind_to_storage_buffer(10)
        r.draw_fullscreen(prog)

    timer.run("raymarch", draw, samples=True)
    fbo.release()
    return timer.run("readback", lambda: context.read_rgba(out))
