"""Deterministic on-the-fly impulses over shell cells (paper Sec. 3.1, docs/MODEL.md s8).

This docstring is the specification the Dr.Jit and GLSL ports follow step for step; the
numbers in brackets are the stream counters of ``hashing.rand_u32``.

Inputs per cell record c (``cells.Cells``: one record per surface layer of a cell, and the
fields baked at its surface point, ``fields``): integer coordinates ``ijk`` (the cell covers
[ijk h, (ijk + 1) h)), the record's layer number ``slot`` (0: the nearest), the closest surface point
``P`` relative to the cell's corner ``ijk h`` (``P_local = (P / h - ijk) h``: exact, so a
surface point on a cell face belongs to exactly one cell), the unit normal ``N`` and unit
tangent ``T`` there, and the field values ``density d`` in [0, 1], ``bend theta`` and
``spin phi`` (radians), ``scale`` (3 positive factors) and ``tint`` (rgb). Shell parameters:
seed, mean impulses per cell ``lam`` (impulses per h^2 of surface), height range
[h_min, h_max], weight range [w_min, w_max], jitters, profile image and its tiling.

For record c with key = layer_key(cell_key(i, j, k, seed), slot) (the cell's key for its
nearest layer, a stream of its own for each further layer: ``hashing.layer_key``):

1. Candidate count [0]: n = #{k : CDF[k] <= rand_u32(key, 0)}, CDF the uint32 table of
   :func:`count_table` (Poisson of mean 3 lam, capped at ``MAX_CANDIDATES``). The table is
   computed once here and given to the ports as integers, so the count is exact everywhere.
2. For candidate j in 0..n-1, u_q = rand01(rand_u32(key, 1 + 16 j + q)):
   - B = N x T;  c0 = (0.5, 0.5, 0.5) h - ((0.5, 0.5, 0.5) h - P_local) . N  N  (the cell's
     centre projected on the tangent plane, cell-local)
   - p0 = c0 + L (u_0 - 1/2) T + L (u_1 - 1/2) B,  L = sqrt(3) h: the square of side L holds
     the plane's section of the cube, so every point of the section is a candidate site
   - p = p0 + (h_min + (h_max - h_min) u_2) N                       (height offset, Fig. 2)
   - keep only if 0 <= p < h on all three axes (cell-local): each point of the (shifted)
     tangent plane belongs to one cell, so the kept impulses have exactly lam / h^2 per unit
     of surface. (The paper projects random points of the cube; that concentrates impulses
     near the cube's centre, so we sample the plane's section uniformly instead.)
   - open-boundary cut: keep only if dot(p0, cut.xyz) <= cut.w (the record's layer's nearest
     boundary edge, ``cells.shell_cells``; all zeros, which keeps everything, except near an
     open mesh's boundary)
   - profile (Fig. 5): uv = frac((u_0 - 1/2, u_1 - 1/2) sqrt(3) tiles + 1/2) (tangent-plane
     coordinates in units of h / tiles, 0.5 at the projected centre); I = image[min(floor(uv.y
     H), H-1), min(floor(uv.x W), W-1)] (row 0 at v = 0, nearest sample, periodic)
   - density test: keep only if u_3 < d I                                (Eq. 2, xi_j)
   - weight w = w_min + (w_max - w_min) u_4;  spin = phi + spin_jitter (2 u_5 - 1);
     bend = theta + bend_jitter (2 u_6 - 1);  s = scale (1 + scale_jitter (2 u_7 - 1))
   - frame R_s = [T B N] Ry(bend) Rz(spin): spin about the kernel's own up axis, then tilt
     it from N towards T by ``bend`` (a combed field bends fur along T); F = R_s diag(s).
3. Each kept impulse carries the kernel's Gaussians (``kernel.Kernel``): Gaussian g gets
   mean p_world + F m_g, frame F R_g, scales s_g, mass a_g |w| |det F| (K_j(x) = k(F^-1 (x - p))
   literally: a bigger kernel is the same material over more volume) and colour c_g * tint.

Slots 8..15 are reserved. The order of impulses is (cell order, candidate order); a port
must keep (cell, candidate) as the impulse's identity for comparisons.
Float comparisons (the cell test and the density test) are done in cell-local coordinates,
so float32 ports agree with this float64 model except for candidates within ~1e-6 h of a cell
face or of the density threshold; tests count those and bound them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import poisson

from .. import layout
from . import hashing
from .gaussian import GaussianSet

MAX_CANDIDATES = layout.MAX_CANDIDATES     # 64: the count table's length
MAX_LAMBDA = 32.0 / 3.0          # mean kept impulses per cell: 3 lam <= 32 candidates
MAX_IMPULSES = 1 << 24           # the cap of one generation (16.7 M impulses)
SQRT3 = np.sqrt(3.0)
SLOT = {"u_T": 0, "u_B": 1, "height": 2, "density": 3, "weight": 4, "spin": 5, "bend": 6,
        "scale": 7}


def count_table(lam: float) -> np.ndarray:
    """uint32 CDF table of the candidate count: count = #{k: table[k] <= u}, u uniform u32.

    table[k] = round(2^32 P(N <= k)) for N ~ Poisson(3 lam), k = 0..MAX_CANDIDATES-1, clamped
    to 2^32 - 1 (so that the count never exceeds MAX_CANDIDATES).
    """
    if not (0 <= lam <= MAX_LAMBDA):
        raise ValueError(f"impulses_per_cell must be in [0, {MAX_LAMBDA:.3f}], got {lam}")
    k = np.arange(MAX_CANDIDATES)
    cdf = poisson.cdf(k, 3.0 * lam) if lam > 0 else np.ones(MAX_CANDIDATES)
    return np.minimum(np.round(cdf * 2.0 ** 32), 2.0 ** 32 - 1).astype(np.uint32)


@dataclass
class ShellParams:
    """The shell texture's scalar parameters (scene ``[shell]``)."""

    cell_size: float = 0.05
    impulses_per_cell: float = 1.0
    seed: int = 0
    height: tuple = (0.0, 0.0)
    weight: tuple = (1.0, 1.0)
    spin_jitter: float = np.pi          # radians
    bend_jitter: float = 0.0            # radians
    scale_jitter: float = 0.0           # relative
    profile_tiles: float = 1.0
    truncation: float = 3.0


@dataclass
class Impulses:
    """Kept impulses, one row each."""

    cell: np.ndarray        # (M,) int64 index into the cell arrays
    candidate: np.ndarray   # (M,) int64 candidate number j within the cell
    position: np.ndarray    # (M, 3) float64 world
    frame: np.ndarray       # (M, 3, 3) R_s (orthonormal columns T', B', N')
    scale: np.ndarray       # (M, 3)
    weight: np.ndarray      # (M,)
    tint: np.ndarray        # (M, 3)

    def __len__(self):
        return len(self.cell)


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1),
                     np.stack([-s, z, c], -1)], -2)


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


def sample_profile(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest, periodic lookup of the profile image (H, W) at uv in [0, 1)^2 (step 2)."""
    H, W = image.shape
    ix = np.minimum(np.floor(uv[..., 0] * W).astype(np.int64), W - 1)
    iy = np.minimum(np.floor(uv[..., 1] * H).astype(np.int64), H - 1)
    return image[iy, ix].astype(np.float64)


def generate(ijk, h, P_local, N, T, fields, params: ShellParams, profile=None,
             chunk: int = 1 << 14, cut=None, slot=None, progress=None) -> Impulses:
    """The kept impulses of the given cells (steps 1-2 above), vectorized over cells.

    ``fields``: mapping with per-cell arrays ``density`` (C,), ``bend`` (C,), ``spin`` (C,),
    ``scale`` (C, 3), ``tint`` (C, 3). ``profile``: (H, W) float image in [0, 1] or None.
    ``cut``: (C, 4) open-boundary cuts (``cells.Cells.cut``) or None (no boundary).
    ``slot``: (C,) layer numbers of the records (``cells.Cells.slot``) or None (all 0).
    ``progress``: as ``cells.shell_cells``'s, told of the cells done.
    """
    from .cells import _quiet
    ijk = np.asarray(ijk, np.int64).reshape(-1, 3)
    table = count_table(params.impulses_per_cell)
    prof = np.ones((1, 1), np.float32) if profile is None else np.asarray(profile, np.float32)
    with (progress or _quiet)("impulses", len(ijk)) as update:
        parts = _generate_chunks(ijk, h, P_local, N, T, fields, params, table, prof, chunk,
                                 cut, slot, update)
    if not parts:
        return Impulses(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)),
                        np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)))
    return Impulses(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                      ("cell", "candidate", "position", "frame", "scale", "weight", "tint")))


def _generate_chunks(ijk, h, P_local, N, T, fields, params, table, prof, chunk, cut, slot,
                     update) -> list:
    """The impulses of ``generate``, a chunk of cells at a time (capped at MAX_IMPULSES)."""
    parts = []
    total = 0
    for a in range(0, len(ijk), chunk):
        sl = slice(a, a + chunk)
        part = _generate_chunk(ijk[sl], h, np.asarray(P_local[sl], np.float64),
                               np.asarray(N[sl], np.float64), np.asarray(T[sl], np.float64),
                               {k: np.asarray(v)[sl] for k, v in fields.items()},
                               params, table, prof, None if cut is None else
                               np.asarray(cut[sl], np.float64),
                               None if slot is None else np.asarray(slot[sl]))
        part.cell += a
        total += len(part)
        if total > MAX_IMPULSES:
            raise ValueError(f"more than {MAX_IMPULSES} impulses (the cap of one generation): "
                             "lower shell.impulses_per_cell or raise shell.cell_size")
        parts.append(part)
        update(min(chunk, len(ijk) - a))
    return parts


def _generate_chunk(ijk, h, P_local, N, T, fields, p: ShellParams, table, prof,
                    cut=None, slot=None) -> Impulses:
    key = hashing.cell_key(ijk[:, 0], ijk[:, 1], ijk[:, 2], p.seed)
    if slot is not None:
        key = hashing.layer_key(key, slot)
    count = np.searchsorted(table, hashing.rand_u32(key, 0), side="right")  # #{table <= u}
    nmax = int(count.max()) if len(count) else 0
    j = np.arange(nmax)
    live = j[None, :] < count[:, None]                                   # (C, nmax)

    def u(slot):
        return hashing.rand01(hashing.rand_u32(key[:, None], (1 + 16 * j + slot)[None, :]))

    B = np.cross(N, T)
    centre = np.full(3, 0.5 * h)
    c0 = centre - np.sum((centre - P_local) * N, -1, keepdims=True) * N   # (C, 3)
    L = SQRT3 * h
    u0, u1 = u(0), u(1)
    hgt = p.height[0] + (p.height[1] - p.height[0]) * u(2)
    p0 = (c0[:, None] + (L * (u0 - 0.5))[..., None] * T[:, None]
          + (L * (u1 - 0.5))[..., None] * B[:, None])
    loc = p0 + hgt[..., None] * N[:, None]
    inside = np.all((loc >= 0) & (loc < h), -1)
    if cut is not None:
        inside &= np.einsum("cjk,ck->cj", p0, cut[:, :3]) <= cut[:, 3:4]
    uv = np.stack([u0 - 0.5, u1 - 0.5], -1) * (SQRT3 * p.profile_tiles) + 0.5
    uv = uv - np.floor(uv)
    dens = np.asarray(fields["density"], np.float64)[:, None] * sample_profile(prof, uv)
    keep = live & inside & (u(3) < dens)
    ci, cj = np.nonzero(keep)
    w = p.weight[0] + (p.weight[1] - p.weight[0]) * u(4)[ci, cj]
    spin = np.asarray(fields["spin"], np.float64)[ci] + p.spin_jitter * (2 * u(5)[ci, cj] - 1)
    bend = np.asarray(fields["bend"], np.float64)[ci] + p.bend_jitter * (2 * u(6)[ci, cj] - 1)
    s = np.asarray(fields["scale"], np.float64)[ci] * (1 + p.scale_jitter
                                                        * (2 * u(7)[ci, cj] - 1))[:, None]
    tbn = np.stack([T[ci], B[ci], N[ci]], -1)                             # columns T B N
    frame = tbn @ _rot_y(bend) @ _rot_z(spin)
    pos = ijk[ci].astype(np.float64) * h + loc[ci, cj]
    return Impulses(ci.astype(np.int64), cj.astype(np.int64), pos, frame, s, w,
                    np.asarray(fields["tint"], np.float64)[ci])


def explicit(position, scale=1.0, weight=1.0, tint=1.0, rotation=(0.0, 0.0, 0.0), axes=None,
             candidate: int = 0) -> Impulses:
    """One explicit impulse (a scene's ``[[impulse]]``, docs/MODEL.md s8): at ``position``,
    framed by ``axes`` (3 column vectors, normalized: their lengths are not a scale) or by
    Euler XYZ ``rotation`` in degrees, with per-axis ``scale``, ``weight`` and ``tint``; its
    Gaussians come from ``to_gaussians`` as for generated impulses. Raises ValueError naming
    the bad argument."""
    from .kernel import euler_xyz_deg
    from .limits import MAX_COORD, MAX_RADIANCE, MAX_WEIGHT, SCALE_RANGE
    if axes is not None:
        frame = _numbers("axes", axes, (3, 3), "3 column vectors of 3 numbers each "
                         "([[x, y, z], [x, y, z], [x, y, z]])").T
        if not np.all(np.isfinite(frame) & (np.abs(frame) <= MAX_COORD)):
            raise ValueError(f"axes: expected 3 column vectors of finite numbers in "
                             f"[{-MAX_COORD:g}, {MAX_COORD:g}]")
        frame = frame / np.maximum(np.linalg.norm(frame, axis=0, keepdims=True), 1e-300)
        if not abs(np.linalg.det(frame)) >= 1e-12:
            raise ValueError("axes: expected 3 independent column vectors")
    else:
        rot = _numbers("rotation", rotation, (3,), "3 angles in degrees")
        if not np.all(np.abs(rot) <= MAX_COORD):
            raise ValueError(f"rotation: expected 3 finite angles in [{-MAX_COORD:g}, "
                             f"{MAX_COORD:g}] degrees, got {rot.tolist()}")
        frame = euler_xyz_deg(rot[None])[0]
    pos = _numbers("position", position, (3,), "3 numbers [x, y, z]")
    sc = np.broadcast_to(_numbers("scale", scale, (3,), "a number or 3 numbers", True),
                         (3,)).copy()
    tint = np.broadcast_to(_numbers("tint", tint, (3,), "a number or 3 numbers [r, g, b]",
                                    True), (3,)).copy()
    weight = _numbers("weight", weight, (), "a number")
    w = float(weight)
    # ranges (model.limits): beyond them the float32 renderers overflow
    for name, v, lo, hi in (("position", pos, -MAX_COORD, MAX_COORD),
                            ("scale", sc, SCALE_RANGE[0], SCALE_RANGE[1]),
                            ("tint", tint, 0.0, MAX_RADIANCE),
                            ("weight", np.array(w), -MAX_WEIGHT, MAX_WEIGHT)):
        if not np.all(np.isfinite(v) & (v >= lo) & (v <= hi)):
            raise ValueError(f"{name}: expected finite numbers in [{lo:g}, {hi:g}], got "
                             f"{np.atleast_1d(v).tolist()}")
    return Impulses(np.array([-1]), np.array([int(candidate)]), pos[None], frame[None], sc[None],
                    np.array([w]), tint[None])


def derived_fault(kernel, scale, weight_hi: float, tint, jitter: float = 0.0):
    """What keeps the Gaussians of impulses (step 3) out of the ranges of ``model.limits``:
    None, or (row, name, message) for the first row of ``scale`` (R, 3) / ``tint`` (R, 3)
    (per impulse, or per cell with ``jitter``: shell.scale_jitter) that does it, ``name``
    being "scale" or "tint". A Gaussian's sigmas lie between min(s) min(s_g) and
    max(s) max(s_g) (s the impulse's scale, s_g the kernel's nonzero scales), its mass is
    a_g |w| |det F| and its colour c_g tint: each must stay in its range, so that no
    covariance is 0 or non-finite and no mass or colour overflows float32."""
    from .limits import MAX_MASS, MAX_RADIANCE, SCALE_RANGE
    ks = np.asarray(kernel.scale, np.float64)
    k_lo, k_hi = float(ks[ks > 0].min()), float(ks.max())
    scale = np.asarray(scale, np.float64)
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        lo = scale.min(1) * (1 - jitter) * k_lo
        hi = scale.max(1) * (1 + jitter) * k_hi
        mass = float(np.max(kernel.mass)) * weight_hi * np.prod(scale, 1) * (1 + jitter) ** 3
        col = float(np.max(kernel.colour)) * np.asarray(tint, np.float64).max(1)
    a, b = SCALE_RANGE
    for bad, name, what in (
            (~((lo >= a) & (hi <= b)), "scale", lambda i: (
                f"makes the kernel's sigmas {lo[i]:.3g} to {hi[i]:.3g} (kernel scales {k_lo:g}"
                f" to {k_hi:g} x scale x (1 +- shell.scale_jitter)); expected sigmas in "
                f"[{a:g}, {b:g}], so a scale in [{a / k_lo / (1 - jitter):.3g}, "
                f"{b / k_hi / (1 + jitter):.3g}] with this kernel")),
            (~(mass <= MAX_MASS), "scale", lambda i: (
                f"makes a Gaussian's mass {mass[i]:.3g} (kernel mass x |weight| x the scales' "
                f"product); expected at most {MAX_MASS:g}")),
            (~(col <= MAX_RADIANCE), "tint", lambda i: (
                f"makes a Gaussian's colour {col[i]:.3g} (kernel colour x tint); expected at "
                f"most {MAX_RADIANCE:g}"))):
        if bad.any():
            i = int(np.argmax(bad))
            return i, name, what(i)
    return None


def _numbers(name: str, v, shape: tuple, what: str, scalar: bool = False) -> np.ndarray:
    """``v`` as float64 numbers of ``shape`` (``scalar``: or one number); a ValueError naming
    ``name`` and the expected shape ``what`` otherwise."""
    ok = not isinstance(v, (bool, str, bytes, dict))
    try:
        a = np.asarray(v, np.float64) if ok else None
    except (ValueError, TypeError, OverflowError):
        a = None
    if a is None or not (a.shape == shape or (scalar and a.shape == ())):
        r = repr(v)
        raise ValueError(f"{name}: expected {what}, got {r if len(r) <= 60 else r[:60] + '...'}")
    return a


def to_gaussians(imp: Impulses, kernel, truncation: float = 3.0) -> GaussianSet:
    """World-space Gaussians of the impulses (step 3): one row per (impulse, Gaussian)."""
    G = len(kernel)
    F = imp.frame * imp.scale[:, None, :]                                 # R_s diag(s)
    detF = np.abs(np.prod(imp.scale, -1))
    mean = imp.position[:, None] + np.einsum("mij,gj->mgi", F, kernel.offset)
    frame = np.einsum("mij,gjk->mgik", F, kernel.rotation)
    scale = np.broadcast_to(kernel.scale[None], (len(imp), G, 3))
    mass = kernel.mass[None] * (np.abs(imp.weight) * detF)[:, None]
    colour = kernel.colour[None] * imp.tint[:, None]
    idx = np.repeat(np.arange(len(imp)), G)
    return GaussianSet(mean.reshape(-1, 3), frame.reshape(-1, 3, 3), scale.reshape(-1, 3),
                       mass.reshape(-1), colour.reshape(-1, 3), truncation, idx)
