"""Dr.Jit twin of ``model.gaussian`` (docs/MODEL.md s2 and s3): Gaussian records in device
arrays and the closed-form optical depth of a truncated Gaussian along a ray.

A record is what a ray needs of one Gaussian, precomputed on the host in float64 and stored
as float32: 14 floats packed in a 16-float row (64 bytes, one cache line: a walk's candidate
costs one memory line and one packet load, not five scattered ones; docs/REFERENCE.md) plus
the colour (3 floats apart, read only at events):

    W     (3x3)  rows Q_0 / sx, Q_1 / sy, Q_2  (Q = M^-1): whitened x, y; the sheet axis unscaled
    mean  (3)    relative to ``GaussianRecords.centre`` (float64 on the host: kernels far from
                 the origin keep their float32 precision: at 1e5 units a float32 has a 0.008 step)
    sz    (1)    0 for a sheet
    pref  (1)    a |det Q| / (2 pi sx sy)
    colour(3)

``along_ray`` is ``model.gaussian.along_ray`` term for term (sz multiplied in by hand, never
1/sz), so sheets and grazing rays come out of the same code; optical depths are capped at
``TAU_MAX`` (a ray inside a sheet: opacity 1, never inf - inf). No numpy inside: the functions
are traced into the renderers' kernels (``cuda_ad_rgb`` runs the same code).
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..model.gaussian import GaussianSet

# the mode of the walks' branches (dr.if_stmt) and nested loops, all inside symbolic loops:
# said explicitly, so that differentiating a render (Dr.Jit's AD of the loops) does not pick
# it and print "forcing conditional statement to symbolic mode" for each of them
NESTED_MODE = "symbolic"

TAU_MAX = 1e30
SQRT2 = float(np.sqrt(2.0))
INV_SQRT_2PI = float(1.0 / np.sqrt(2.0 * np.pi))
FLOATS_PER_RECORD = 19          # the 16-float geometry row (2 of padding) + colour
ROW = 16                        # floats per geometry row: W (9), mean (3), sz, pref, pad (2)


def records_numpy(gs: GaussianSet, centre):
    """Host-side float64 precomputation of the records: dict of float32 arrays."""
    Q = gs.inverse_frame()
    sx, sy, sz = gs.scale.T
    W = Q.copy()
    W[:, 0] /= sx[:, None]
    W[:, 1] /= sy[:, None]
    pref = gs.mass * np.abs(np.linalg.det(Q)) / (2 * np.pi * sx * sy)
    return {"W": W.reshape(-1, 9).astype(np.float32),
            "mean": (gs.mean - np.asarray(centre, np.float64)).astype(np.float32),
            "sz": sz.astype(np.float32), "pref": pref.astype(np.float32),
            "colour": gs.colour.astype(np.float32)}


class GaussianRecords:
    """N Gaussian records in device arrays (current variant), gathered by index."""

    def __init__(self, gs: GaussianSet, centre=None, with_axis: bool = False):
        if centre is None:
            centre = 0.5 * (gs.mean.min(0) + gs.mean.max(0)) if len(gs) else np.zeros(3)
        self.centre = np.asarray(centre, np.float64)
        self.truncation = float(gs.truncation)
        self.count = len(gs)
        # every Gaussian the same colour (tints multiply them all alike): the tracers skip
        # the Rao-Blackwellized colour of an event, which is then that colour
        self.one_colour = bool(len(gs) == 0 or np.all(gs.colour == gs.colour[:1]))
        r = records_numpy(gs, self.centre)
        rows = np.zeros((len(gs), ROW), np.float32)
        rows[:, 0:9], rows[:, 9:12] = r["W"], r["mean"]
        rows[:, 12], rows[:, 13] = r["sz"], r["pref"]
        rows[:, 14] = np.arange(len(gs), dtype=np.uint32).view(np.float32)    # uid (i, 0)
        self.geom = packet_array(rows)
        self.colour = mi.Float(r["colour"].ravel())
        self.axis = mi.Float(long_axis(gs).astype(np.float32).ravel()) if with_axis else None

    @property
    def nbytes(self) -> int:
        return 4 * (FLOATS_PER_RECORD + (3 if self.axis is not None else 0)) * self.count

    def _rows(self):
        return np.array(self.geom, np.float32).reshape(-1, ROW)

    @property
    def sz(self):
        """Every record's sz (a device array, for host-side bounds)."""
        return mi.Float(self._rows()[:, 12])

    @property
    def pref(self):
        return mi.Float(self._rows()[:, 13])

    @pref.setter
    def pref(self, value):
        """Rewrite every record's prefactor (look-dev density scale; geometry kept)."""
        rows = self._rows()
        rows[:, 13] = np.array(value, np.float32)
        self.geom = packet_array(rows)

    def frame(self, idx, active=True):
        """W of the Gaussians ``idx`` (row 2: a sheet's normal axis)."""
        return self.gather(idx, active)[0]

    def colour_of(self, idx, active=True):
        """The colours of the Gaussians ``idx``."""
        return dr.gather(mi.Color3f, self.colour, mi.UInt32(idx), active)

    def gather(self, idx, active=True, colour=True, uid=False):
        """(W, mean, sz, pref, colour) of the Gaussians ``idx`` (mi.UInt32): one packet load
        of the 16-float row, the colour apart (unused, it is never loaded; ``colour=False``:
        None); with ``uid``, also the records' uid (two UInt32 from the row's spare floats:
        the same for every record of one Gaussian, ``pool``)."""
        idx = mi.UInt32(idx)
        g = dr.gather(mi.ArrayXf, self.geom, idx, active, shape=(ROW, dr.width(idx)))
        W = mi.Matrix3f(g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7], g[8])
        out = (W, mi.Point3f(g[9], g[10], g[11]), mi.Float(g[12]), mi.Float(g[13]),
               self.colour_of(idx, active) if colour else None)
        if uid:
            out += ((dr.reinterpret_array(mi.UInt32, mi.Float(g[14])),
                     dr.reinterpret_array(mi.UInt32, mi.Float(g[15]))),)
        return out

    def uid_of(self, idx, active=True):
        """The uid (two UInt32) of records ``idx``."""
        idx = mi.UInt32(idx)
        return (dr.reinterpret_array(mi.UInt32, dr.gather(mi.Float, self.geom, idx * ROW + 14,
                                                          active)),
                dr.reinterpret_array(mi.UInt32, dr.gather(mi.Float, self.geom, idx * ROW + 15,
                                                          active)))


def packet_array(rows: np.ndarray):
    """A device array of float32 rows of ``ROW`` floats, from host memory aligned to a row
    (64 bytes). Dr.Jit gathers a row as one packet (a vector load per lane and a transpose)
    only from an aligned base; from numpy's default 16- or 32-byte alignment it falls back to
    a gather per float, 14 per candidate (on the LLVM backend)."""
    flat = np.ascontiguousarray(rows, np.float32).ravel()
    buf = np.empty(flat.size + ROW, np.float32)
    off = (-buf.ctypes.data % (4 * ROW)) // 4
    aligned = buf[off:off + flat.size]
    aligned[:] = flat
    return mi.Float(aligned)


def long_axis(gs: GaussianSet) -> np.ndarray:
    """Unit direction of each Gaussian's longest axis (a fibre's tangent, a blade's length)."""
    ms = gs.frame * gs.scale[:, None, :]
    k = np.argmax(np.linalg.norm(ms, axis=1), axis=1)
    a = ms[np.arange(len(gs)), :, k]
    return a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-300)


@dataclass
class RayGaussian:
    """One Gaussian seen along o + t d: centre t_c, width sigma (0: sheet), support
    half-width sigma * w (w = 0: missed) and line mass (docs/MODEL.md s3)."""

    t_c: mi.Float
    sigma: mi.Float
    w: mi.Float
    line: mi.Float

    def u(self, t):
        """Clamped erf argument (t - t_c) / (sigma sqrt 2) in [-w/sqrt2, w/sqrt2]."""
        dt = t - self.t_c
        u = dr.select(self.sigma > 0, dt / (self.sigma * SQRT2), dr.copysign(dr.inf, dt))
        lim = self.w * (1.0 / SQRT2)
        return dr.clip(u, -lim, lim)

    def optical_depth(self, t0, t1):
        """tau(t0, t1), t0 <= t1; erf tails are safe here: truncation keeps |u| <= r_c/sqrt2."""
        return _depth(self.line, self.u(t0), self.u(t1))

    def optical_depth_sparse(self, t0, t1):
        """``optical_depth`` with its two erf in a real branch, run only where some lane's
        [t0, t1] meets the support (u0 < u1): the same value, bit for bit (equal clamped
        arguments give 0 either way). Most candidates of a cell miss a ray's segment of it,
        so a packet often skips the erf."""
        ua, ub = self.u(t0), self.u(t1)
        return dr.if_stmt((self.line, ua, ub), (self.line > 0) & (ua < ub), _depth,
                          lambda line, ua, ub: dr.zeros(mi.Float, dr.width(line)),
                          label="optical_depth", mode=NESTED_MODE)

    def extinction(self, t):
        """g(o + t d) of a volumetric Gaussian (a sheet: 0, it is a jump of optical_depth)."""
        dt = t - self.t_c
        sig = dr.select(self.sigma > 0, self.sigma, 1.0)
        inside = (self.sigma > 0) & (dr.abs(dt) < self.sigma * self.w)
        val = self.line * INV_SQRT_2PI / sig * dr.exp(-0.5 * dr.square(dt / sig))
        return dr.select(inside, val, 0.0)

    def support(self):
        """[t_lo, t_hi] of the truncated support along the ray (empty when w = 0)."""
        half = self.sigma * self.w
        return self.t_c - half, self.t_c + half


def _depth(line, ua, ub):
    """Optical depth between clamped erf arguments ua <= ub of a line mass (capped)."""
    return dr.minimum(0.5 * line * (dr.erf(ub) - dr.erf(ua)), TAU_MAX)


def along_ray(W, mean, sz, pref, o, d, truncation=3.0) -> RayGaussian:
    """The closed form of docs/MODEL.md s3 for rays o + t d (|d| = 1, o relative to the centre)."""
    return _line_form(pref, *_whitened(W, mean, sz, o, d), truncation)


def segment_depth(W, mean, sz, pref, o, d, t0, t1, truncation=3.0, active=True):
    """``along_ray(...).optical_depth(t0, t1)``, bit for bit, with everything after the
    Mahalanobis distance in a real branch (``dr.if_stmt``): a packet whose active lanes all
    pass their Gaussian's truncated support by skips the line form and the erf (most
    candidates of a cell do: 83 % contribute nothing on the fur bunny)."""
    szd2, inv, e2, sod, sz = _whitened(W, mean, sz, o, d)

    def tail(pref, szd2, inv, e2, sod, sz, t0, t1):
        return _line_form(pref, szd2, inv, e2, sod, sz, truncation).optical_depth_sparse(t0, t1)
    return dr.if_stmt((pref, szd2, inv, e2, sod, sz, t0, t1),
                      mi.Bool(active) & (e2 < truncation * truncation), tail,
                      lambda pref, *_: dr.zeros(mi.Float, dr.width(pref)), label="segment_depth", mode=NESTED_MODE)


def _whitened(W, mean, sz, o, d):
    """(sz |d'|)^2, its reciprocal (0 for a ray in a sheet's plane), the squared Mahalanobis
    distance of the ray's line, sz^2 (o'.d') and sz: the first half of ``along_ray``."""
    v = o - mean
    a, b, c = W @ v                 # whitened origin: (qo_x/sx, qo_y/sy, qo_z)
    da, db, dc = W @ d              # whitened direction
    szd2 = dr.square(sz) * (dr.square(da) + dr.square(db)) + dr.square(dc)   # (sz |d'|)^2
    cs2 = (dr.square(b * dc - c * db) + dr.square(c * da - a * dc)
           + dr.square(sz * (a * db - b * da)))                              # sz^2 |o' x d'|^2
    sod = dr.square(sz) * (a * da + b * db) + c * dc                         # sz^2 (o'.d')
    ok = szd2 > 0
    inv = dr.select(ok, dr.rcp(szd2), 0.0)
    e2 = dr.select(ok, cs2 * inv, dr.select(cs2 > 0, dr.inf, 0.0))           # Mahalanobis^2
    return szd2, inv, e2, sod, sz


def _line_form(pref, szd2, inv, e2, sod, sz, truncation):
    """The second half of ``along_ray``: centre, width, support and line mass."""
    ok = szd2 > 0
    rc2 = truncation * truncation
    hit = e2 < rc2
    szd = dr.sqrt(szd2)
    line = dr.select(ok, pref * dr.exp(-0.5 * dr.select(hit, e2, 0.0)) / szd, TAU_MAX)
    line = dr.select(hit, dr.minimum(line, TAU_MAX), 0.0)
    return RayGaussian(t_c=-sod * inv, sigma=sz * dr.sqrt(inv),
                       w=dr.sqrt(dr.select(hit, rc2 - e2, 0.0)), line=line)


def one_minus_exp(x):
    """1 - exp(-x) without cancellation for small x >= 0."""
    return dr.select(x < 1e-3, x * (1.0 - x * (0.5 - x * (1.0 / 6.0))), 1.0 - dr.exp(-x))


def neg_log_one_minus(x):
    """-log(1 - x) for x in [0, 1), without cancellation for small x."""
    return dr.select(x < 1e-3, x * (1.0 + x * (0.5 + x * (1.0 / 3.0))), -dr.log(1.0 - x))
