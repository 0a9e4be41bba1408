"""Impulses generated on the GPU (compute shaders), bit-identical in their integer parts.

``shaders/impulses.comp`` is the GLSL port of ``mi_shellnoise.model.impulses`` (its docstring
is the spec): one invocation per shell cell hashes the cell, draws the candidate count from
the same integer CDF table and keeps candidates by the cell test and the density test, in
float32 cell-local coordinates. ``shaders/expand.comp`` turns impulses into world Gaussians
(``impulses.to_gaussians``) with orthonormal frames (one-sided Jacobi SVD). The host uploads
per-cell arrays (cells + baked fields) and the kernel as uniforms, never an impulse: a field
edit reruns both shaders, a kernel edit reruns ``expand`` only.

Impulses are appended with an atomic counter, so their buffer order is not numpy's; each
carries its (cell, candidate) identity (``read_impulses``) for comparisons.
"""
from __future__ import annotations

import numpy as np

from mi_shellnoise import layout

from . import context

IMP_RECORD = 24          # 6 vec4: pos+w, 3 frame columns + scale, tint, (cell, candidate)
_SHADERS: dict = {}      # context -> (impulses, expand) compute shaders


class Generator:
    def __init__(self, ctx, noise, anchor=None):
        self.ctx = ctx
        key = id(ctx)
        if key not in _SHADERS:
            _SHADERS[key] = (context.compute(ctx, "impulses.comp"),
                             context.compute(ctx, "expand.comp", {"KG": layout.MAX_GAUSSIANS}))
        self.cs_imp, self.cs_exp = _SHADERS[key]
        self.bufs: dict = {}
        self.truncation = float(noise.params.truncation)
        self.group_hint = len(noise.kernel)      # Gaussians per impulse (budget check)
        self.source = getattr(noise, "source", "")
        self.n_impulses = 0
        self.n_gaussians = 0
        self.capacity = 0
        self._anchor_point = None if anchor is None else np.asarray(anchor, np.float64)
        self.upload_cells(noise)
        self.set_kernel(noise.kernel)

    # ---------------------------------------------------------------- uploads
    def _buf(self, name, data=None, reserve=0):
        old = self.bufs.pop(name, None)
        if old is not None:
            old.release()
        self.bufs[name] = (self.ctx.buffer(data) if data is not None
                           else self.ctx.buffer(reserve=max(int(reserve), 16)))
        return self.bufs[name]

    def upload_cells(self, noise):
        """Per-cell arrays and shell parameters (what a field edit changes)."""
        p = noise.params
        C = len(noise.ijk)
        rec = layout.pack_cells(noise)                # struct Cell of impulses.comp
        self._buf("cells", rec.tobytes() if C else
                  np.zeros(layout.CELL_RECORD, np.float32).tobytes())
        prof = np.asarray(noise.profile, np.float32)
        self._buf("profile", np.ascontiguousarray(prof).tobytes())
        self.n_cells = C
        self.h = float(noise.h)
        ijk = np.asarray(noise.ijk, np.int64).reshape(-1, 3)
        self.ijk_range = (ijk.min(0), ijk.max(0)) if C else (np.zeros(3, np.int64),) * 2
        # a kernel reaches at most h out of its cell
        self.world_bounds = ((self.ijk_range[0] - 1) * self.h, (self.ijk_range[1] + 2) * self.h)
        # the finest feature: the kernel's smallest Gaussian (its largest sigma), as scaled
        k = noise.kernel
        sf = np.asarray(noise.fields.get("scale", 1.0), np.float64)
        self.feature = float(np.min(np.max(k.scale, 1)) * max(float(sf.min(initial=1.0)), 1e-9)
                             * (1.0 - min(float(p.scale_jitter), 0.9))) if len(k) else 1.0
        table = noise.count_table().astype(np.uint32)
        u = {"h": self.h, "seed": int(p.seed) & 0xFFFFFFFF,
             "height_rng": tuple(map(float, p.height)), "weight_rng": tuple(map(float, p.weight)),
             "spin_jitter": float(p.spin_jitter), "bend_jitter": float(p.bend_jitter),
             "scale_jitter": float(p.scale_jitter), "tiles": float(p.profile_tiles),
             "prof_size": (int(prof.shape[1]), int(prof.shape[0]))}
        self._imp_u = (u, table.tobytes())       # set before each run: shaders are shared
        self._guess = 0          # first run counts only, then the buffer is sized to the count
        self.set_anchor(0.5 * (self.world_bounds[0] + self.world_bounds[1])
                        if self._anchor_point is None else self._anchor_point)

    def set_anchor(self, point):
        """Write positions relative to the corner of the shell's cell nearest ``point`` (world,
        float64; an integer cell offset in the shader, exact): float32 then keeps them precise
        near that point wherever the shell sits. Takes effect at the next ``run_impulses``."""
        self._anchor_point = np.asarray(point, np.float64)
        c = np.floor(self._anchor_point / self.h)
        self.anchor_cell = np.clip(c, *self.ijk_range).astype(np.int64)
        self.anchor = self.anchor_cell * self.h
        self._imp_u[0]["anchor_cell"] = tuple(int(v) for v in self.anchor_cell)
        lo, hi = self.world_bounds
        self.bounds = (lo - self.anchor, hi - self.anchor)     # in the anchor's frame

    def set_kernel(self, kernel):
        """The kernel's Gaussians as uniforms of expand.comp (what a kernel edit changes)."""
        G = len(kernel)
        axes = kernel.rotation * kernel.scale[:, None, :]            # R_g diag(s_g)
        pad = lambda a, shape: np.concatenate([a, np.zeros((layout.MAX_GAUSSIANS - G,) + shape)]).astype(np.float32)  # noqa: E731
        # mat3 uniforms are column-major: each matrix written transposed
        self._exp_u = {"k_offset": pad(kernel.offset, (3,)).tobytes(),
                       "k_axes": pad(np.swapaxes(axes, 1, 2), (3, 3)).tobytes(),
                       "k_mass": pad(kernel.mass, ()).tobytes(),
                       "k_colour": pad(kernel.colour, (3,)).tobytes()}
        self.group = G

    # ---------------------------------------------------------------- runs
    def run_impulses(self):
        """Generate the kept impulses: the buffer grows (and the run repeats) when the count
        exceeds it, and shrinks to 1.25 x the count (a copy) when the first guess was large."""
        cap = self.capacity or self._guess
        context.set_uniforms(self.cs_imp, self._imp_u[0])
        self.cs_imp["count_table"].write(self._imp_u[1])
        while True:
            if cap != self.capacity or "impulses" not in self.bufs:
                self._buf("impulses", reserve=cap * IMP_RECORD * 4)
                self.capacity = cap
            counter = self._buf("counter", np.zeros(4, np.uint32).tobytes())
            self.bufs["cells"].bind_to_storage_buffer(3)
            self.bufs["impulses"].bind_to_storage_buffer(4)
            counter.bind_to_storage_buffer(5)
            self.bufs["profile"].bind_to_storage_buffer(6)
            self.cs_imp["capacity"].value = cap
            context.dispatch(self.cs_imp, self.n_cells)
            self.ctx.memory_barrier()
            n = int(np.frombuffer(counter.read(4), np.uint32)[0])
            if n <= cap:
                break
            # the count is known before the buffers exist: refuse what cannot fit
            from mi_shellnoise import resources
            resources.check_count("realtime generator", n, int(1.25 * n) * (
                IMP_RECORD * 4 + self.group_hint * resources.GPU_GAUSSIAN_BYTES), self.source)
            cap = int(1.25 * n) + 1024
        if cap > 2 * n + 4096:
            small = self.ctx.buffer(reserve=(int(1.25 * n) + 1024) * IMP_RECORD * 4)
            self.ctx.copy_buffer(small, self.bufs["impulses"], n * IMP_RECORD * 4)
            self.bufs.pop("impulses").release()
            self.bufs["impulses"] = small
            self.capacity = int(1.25 * n) + 1024
        self.n_impulses = n
        return n

    def run_expand(self):
        n = self.n_impulses * self.group
        if "gaussians" not in self.bufs or self.bufs["gaussians"].size < max(n, 1) * 80:
            self._buf("gaussians", reserve=max(n, 1) * 80)
        for k, v in self._exp_u.items():
            self.cs_exp[k].write(v)
        self.bufs["impulses"].bind_to_storage_buffer(4)
        self.bufs["gaussians"].bind_to_storage_buffer(7)
        self.cs_exp["group"].value = self.group
        context.dispatch(self.cs_exp, n)
        self.ctx.memory_barrier()
        self.n_gaussians = n

    def buffers(self) -> dict:
        return dict(self.bufs)

    # ---------------------------------------------------------------- readback (tests)
    def read_impulses(self) -> dict:
        """The kept impulses as numpy arrays sorted by (cell, candidate); positions in world
        coordinates (float64: the anchor added back)."""
        M = self.n_impulses
        a = np.frombuffer(self.bufs["impulses"].read(M * IMP_RECORD * 4), np.float32)
        a = a.reshape(M, IMP_RECORD)
        ids = a[:, 20:22].copy().view(np.uint32).astype(np.int64)
        order = np.lexsort((ids[:, 1], ids[:, 0]))
        a, ids = a[order], ids[order]
        frame = np.stack([a[:, 4:7], a[:, 8:11], a[:, 12:15]], -1)   # columns
        return {"cell": ids[:, 0], "candidate": ids[:, 1],
                "position": a[:, 0:3].astype(np.float64) + self.anchor,
                "weight": a[:, 3], "frame": frame, "scale": a[:, [7, 11, 15]],
                "tint": a[:, 16:19], "order": order}

    def read_gaussians(self) -> np.ndarray:
        """(N, 20) float32 Gaussian records in buffer order (gaussians.pack's layout), means
        relative to ``anchor``."""
        n = self.n_gaussians
        return np.frombuffer(self.bufs["gaussians"].read(n * 80), np.float32).reshape(n, 20)
