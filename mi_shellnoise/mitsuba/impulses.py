"""Dr.Jit port of the on-the-fly impulses (``model.impulses``, paper Sec. 3.1, docs/MODEL.md s8):
shell cells in device arrays with a hash table for cell lookup, the candidate -> impulse ->
Gaussian steps of ``model.impulses``' docstring step for step, and n_a / n_rgb at points by
generating the impulses of the 27 neighbour cells on the fly (no storage of impulses).

Float32 here, float64 in the model: the hash, counts and uniforms are bit-identical; the two
float comparisons (the cell test and the density test) agree except for candidates within
~1e-6 h of a cell face or of the threshold (tests count them). Traced code only (no numpy).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import layout
from ..model import hashing as np_hash
from ..model import impulses as np_imp
from . import hashing

TABLE_SEED = 0x9E3779B9
SQRT3 = float(np.sqrt(3.0))


def build_table(ijk: np.ndarray, index: np.ndarray | None = None):
    """Open-addressing hash table (linear probing) of cell coordinates -> record index + 1
    (``index``: the record of each row of ``ijk``, default the row; coordinates unique)."""
    C = len(ijk)
    index = np.arange(C) if index is None else np.asarray(index, np.int64)
    size = 1 << max(4, int(np.ceil(np.log2(max(2 * C, 1)))))
    slot = (np_hash.cell_key(ijk[:, 0], ijk[:, 1], ijk[:, 2], TABLE_SEED).astype(np.int64)
            & (size - 1))
    table = np.zeros(size, np.uint32)
    pending = np.arange(C)
    while len(pending):
        s = slot[pending]
        free = table[s] == 0
        cand, cs = pending[free], s[free]
        _, first = np.unique(cs, return_index=True)       # one winner per free slot
        table[cs[first]] = index[cand[first]] + 1
        won = np.zeros(len(pending), bool)
        won[np.nonzero(free)[0][first]] = True
        pending = pending[~won]
        slot[pending] = (slot[pending] + 1) & (size - 1)
    return table, size


class DeviceShell:
    """A ``ShellNoise`` (procedural) in device arrays: cells, baked fields, tables, kernel."""

    def __init__(self, sn):
        if sn.cells is None:
            raise ValueError("an explicit shell has no procedural cells")
        p = sn.params
        f32 = lambda a: mi.Float(np.ascontiguousarray(a, np.float32).ravel())  # noqa: E731
        self.C = len(sn)
        self.ijk = mi.Int32(np.ascontiguousarray(sn.ijk, np.int32).ravel())
        # layers: a cell's records are consecutive (slot 0, 1, ...); the table finds slot 0
        # and n_layers (on every record) says how many follow
        slot = getattr(sn, "slot", None)
        slot = np.zeros(self.C, np.int64) if slot is None else np.asarray(slot, np.int64)
        first = np.nonzero(slot == 0)[0]
        n_layers = np.diff(np.append(first, self.C))
        self.slot = mi.UInt32(slot.astype(np.uint32))
        self.n_layers = mi.UInt32(np.repeat(n_layers, n_layers).astype(np.uint32))
        self.P_local, self.N, self.T = f32(sn.P_local), f32(sn.N), f32(sn.T)
        cut = sn.cells.cut if sn.cells.cut is not None else np.zeros((self.C, 4))
        self.cut = f32(cut)                    # open-boundary cuts (zeros: none)
        fl = sn.fields
        self.density, self.bend, self.spin = f32(fl["density"]), f32(fl["bend"]), f32(fl["spin"])
        self.scale, self.tint = f32(fl["scale"]), f32(fl["tint"])
        self.table_np = np_imp.count_table(p.impulses_per_cell)
        self.count_table = mi.UInt32(self.table_np)
        prof = np.asarray(sn.profile, np.float32)
        self.prof_hw = prof.shape
        self.profile = f32(prof)
        table, self.size = build_table(np.asarray(sn.ijk, np.int64)[first], first)
        self.table = mi.UInt32(table)
        k = sn.kernel
        self.G = len(k)
        self.k_offset, self.k_rot, self.k_scale = f32(k.offset), f32(k.rotation), f32(k.scale)
        self.k_mass, self.k_colour = f32(k.mass), f32(k.colour)
        self.p = p
        self.h = float(p.cell_size)
        self.truncation = float(p.truncation)

    @property
    def nbytes(self) -> int:
        """Device bytes of the definition: cell records + hash table + tables."""
        return (self.C * (layout.CELL_VALUES + 1) * 4 + self.size * 4 + len(self.table_np) * 4
                + int(np.prod(self.prof_hw)) * 4 + self.G * layout.KERNEL_GAUSSIAN_FLOATS * 4)

    # ------------------------------------------------------------------ traced
    def lookup(self, i, j, k, active=True):
        """(found, index of the cell's first record) of integer cell coordinates, by probing
        the hash table."""
        mask = self.size - 1
        slot = hashing.cell_key(i, j, k, TABLE_SEED) & mask

        def body(slot, found, idx, act):
            e = dr.gather(mi.UInt32, self.table, slot, act)
            c = e - 1
            q = dr.gather(mi.Vector3i, self.ijk, c, act & (e > 0))
            hit = act & (e > 0) & (q.x == i) & (q.y == j) & (q.z == k)
            found |= hit
            idx = dr.select(hit, c, idx)
            act &= (e > 0) & ~hit
            return dr.select(act, (slot + 1) & mask, slot), found, idx, act
        _, found, idx, _ = dr.while_loop((mi.UInt32(slot), mi.Bool(False), mi.UInt32(0),
                                          mi.Bool(active)), lambda s, f, i_, act: act, body,
                                         label="cell_lookup")
        return found, idx

    def count(self, key):
        """Candidate count #{k : table[k] <= rand_u32(key, 0)} (step 1), binary search."""
        u = hashing.rand_u32(key, 0)
        pos = mi.UInt32(0)
        n = layout.MAX_CANDIDATES                    # a power of two: halving steps
        for step in (n >> k for k in range(1, n.bit_length()) if n >> k):
            pos = dr.select(dr.gather(mi.UInt32, self.count_table, pos + step - 1) <= u,
                            pos + step, pos)
        last = dr.gather(mi.UInt32, self.count_table, dr.minimum(pos, n - 1))
        return dr.select((pos == n - 1) & (last <= u), n, pos)

    def candidate(self, c, jj, key, active=True):
        """Candidate ``jj`` of cell ``c`` (step 2): (kept, cell-local position, world
        position, frame R_s, scale s, weight w, tint)."""
        p, h = self.p, self.h

        def u(q):
            return hashing.rand01(hashing.rand_u32(key, 1 + 16 * jj + q))
        ijk = dr.gather(mi.Vector3i, self.ijk, c, active)
        P = dr.gather(mi.Vector3f, self.P_local, c, active)
        N = dr.gather(mi.Vector3f, self.N, c, active)
        T = dr.gather(mi.Vector3f, self.T, c, active)
        B = dr.cross(N, T)
        centre = mi.Vector3f(0.5 * h)
        c0 = centre - dr.dot(centre - P, N) * N
        L = SQRT3 * h
        u0, u1 = u(0), u(1)
        hgt = p.height[0] + (p.height[1] - p.height[0]) * u(2)
        p0 = c0 + (L * (u0 - 0.5)) * T + (L * (u1 - 0.5)) * B
        loc = p0 + hgt * N
        cut = dr.gather(mi.Vector4f, self.cut, c, active)          # open boundary
        inside = dr.all((loc >= 0) & (loc < h)) & \
            (dr.dot(p0, mi.Vector3f(cut.x, cut.y, cut.z)) <= cut.w)
        tiles = SQRT3 * p.profile_tiles
        uvx, uvy = (u0 - 0.5) * tiles + 0.5, (u1 - 0.5) * tiles + 0.5
        uvx, uvy = uvx - dr.floor(uvx), uvy - dr.floor(uvy)
        H, W = self.prof_hw
        ix = dr.minimum(mi.Int32(dr.floor(uvx * W)), W - 1)
        iy = dr.minimum(mi.Int32(dr.floor(uvy * H)), H - 1)
        I = dr.gather(mi.Float, self.profile, mi.UInt32(iy * W + ix), active)
        dens = dr.gather(mi.Float, self.density, c, active) * I
        kept = mi.Bool(active) & inside & (u(3) < dens)
        w = p.weight[0] + (p.weight[1] - p.weight[0]) * u(4)
        spin = dr.gather(mi.Float, self.spin, c, active) + p.spin_jitter * (2 * u(5) - 1)
        bend = dr.gather(mi.Float, self.bend, c, active) + p.bend_jitter * (2 * u(6) - 1)
        s = dr.gather(mi.Vector3f, self.scale, c, active) * (1 + p.scale_jitter * (2 * u(7) - 1))
        tbn = mi.Matrix3f(T.x, B.x, N.x, T.y, B.y, N.y, T.z, B.z, N.z)
        cb, sb, cs, ss = dr.cos(bend), dr.sin(bend), dr.cos(spin), dr.sin(spin)
        ry = mi.Matrix3f(cb, 0, sb, 0, 1, 0, -sb, 0, cb)
        rz = mi.Matrix3f(cs, -ss, 0, ss, cs, 0, 0, 0, 1)
        frame = tbn @ ry @ rz
        pos = mi.Vector3f(ijk) * h + loc
        tint = dr.gather(mi.Color3f, self.tint, c, active)
        return kept, loc, pos, frame, s, w, tint

    def gaussian(self, g, pos, frame, s, w, tint):
        """Gaussian g of an impulse (step 3): (mean, inverse frame Q, scales, mass, colour)."""
        gi = mi.UInt32(g)
        off = dr.gather(mi.Vector3f, self.k_offset, gi)
        Rg = dr.gather(mi.Matrix3f, self.k_rot, gi)
        sg = dr.gather(mi.Vector3f, self.k_scale, gi)
        F = frame @ dr.diag(s)
        mean = pos + F @ off
        Q = Rg.T @ dr.diag(dr.rcp(s)) @ frame.T          # (F R_g)^-1, R_s orthonormal
        mass = dr.gather(mi.Float, self.k_mass, gi) * dr.abs(w) * s.x * s.y * s.z
        return mean, Q, sg, mass, dr.gather(mi.Color3f, self.k_colour, gi) * tint

    def density_at(self, x, mean, Q, sg, mass):
        """Truncated g(x) of volumetric Gaussians (a sheet: 0, it is a distribution)."""
        q = Q @ (x - mean)
        vol = sg.z > 0
        sv = dr.select(vol, sg, 1.0)
        r2 = dr.squared_norm(q / sv)
        detq = dr.abs(dr.det(Q))
        norm = mass * detq / ((2 * np.pi) ** 1.5 * sv.x * sv.y * sv.z)
        return dr.select(vol & (r2 < self.truncation ** 2), norm * dr.exp(-0.5 * r2), 0.0)

    def noise_at(self, x, active=True):
        """(n_a(x), n_rgb(x)) by on-the-fly generation in the 27 neighbour cells (Eq. 2)."""
        h = self.h
        base = mi.Vector3i(dr.floor(x / h))

        def nb_body(n, na, col):
            off = mi.Vector3i(mi.Int32(n % 3) - 1, mi.Int32((n // 3) % 3) - 1,
                              mi.Int32(n // 9) - 1)
            cc = base + off
            found, c0 = self.lookup(cc.x, cc.y, cc.z, active)
            cell = hashing.cell_key(cc.x, cc.y, cc.z, mi.UInt32(self.p.seed))
            ns = dr.select(found, dr.gather(mi.UInt32, self.n_layers, c0, found), 0)

            def layer_body(sh, na, col):          # each layer of the cell: its own stream
                c = c0 + sh
                key = hashing.layer_key(cell, sh)
                cnt = self.count(key)

                def cand_body(jj, na, col):
                    kept, _, pos, frame, s, w, tint = self.candidate(c, jj, key, jj < cnt)
                    for g in range(self.G):
                        mean, Q, sg, mass, colour = self.gaussian(g, pos, frame, s, w, tint)
                        val = dr.select(kept, self.density_at(x, mean, Q, sg, mass), 0.0)
                        na += val
                        col += val * colour
                    return jj + 1, na, col
                _, na, col = dr.while_loop((mi.UInt32(0), na, col), lambda jj, *_: jj < cnt,
                                           cand_body, label="candidates")
                return sh + 1, na, col
            _, na, col = dr.while_loop((mi.UInt32(0), na, col), lambda sh, *_: sh < ns,
                                       layer_body, label="layers")
            return n + 1, na, col
        _, na, col = dr.while_loop((mi.UInt32(0), mi.Float(0.0), mi.Color3f(0.0)),
                                   lambda n, *_: n < 27, nb_body, label="neighbours")
        return na, dr.select(na > 0, col / dr.select(na > 0, na, 1.0), 0.0)

    def all_candidates(self):
        """Every (cell, candidate) of the shell, generated on the device (tests, export):
        dict of numpy arrays of the kept impulses, ordered like ``model.impulses``."""
        C = self.C
        c = dr.arange(mi.UInt32, C)
        ijk = dr.gather(mi.Vector3i, self.ijk, c)
        key = hashing.layer_key(hashing.cell_key(ijk.x, ijk.y, ijk.z, mi.UInt32(self.p.seed)),
                                dr.gather(mi.UInt32, self.slot, c))
        cnt = np.array(self.count(key))
        cells = np.repeat(np.arange(C), cnt)
        jj = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        ci, ji = mi.UInt32(cells.astype(np.uint32)), mi.UInt32(jj.astype(np.uint32))
        kc = dr.gather(mi.UInt32, key, ci)
        kept, loc, pos, frame, s, w, tint = self.candidate(ci, ji, kc)
        kept = np.array(kept)
        out = {"cell": cells[kept], "candidate": jj[kept], "count": cnt}
        for name, v in (("local", loc), ("position", pos), ("scale", s), ("weight", w),
                        ("tint", tint)):
            a = np.array(v)
            out[name] = (a.T if a.ndim == 2 else a)[kept]
        out["frame"] = np.array(frame).transpose(2, 0, 1)[kept] if np.array(frame).ndim == 3 \
            else np.array(frame)[kept]
        return out
