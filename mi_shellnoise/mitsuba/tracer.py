"""Exact emission-absorption along rays through a candidate grid (paper Eq. 5-6, MODEL.md s4).

    L = (1 - T) * E[ n_rgb(x(t*)) ] + T * L_bg,   T = exp(-A(l)) exactly (closed form),
    t* ~ n_a(x(t)) exp(-A(t)) / (1 - T)            (the free-flight distance, conditioned on an
                                                    event before l, sampled exactly)

This is Eq. 5 rewritten as an expectation: the integrand c(t) n_a exp(-A) equals
(1 - T) n_rgb(t) p(t). One pass of the 3D-DDA sums the closed-form optical depth tau_k of
every cell segment (the exact sum of its candidates' truncated erf differences; sheets are
jumps) and picks the event cell k with probability exp(-A_k)(1 - exp(-tau_k)) / (1 - T) by
weighted reservoir sampling (one uniform per cell, no second walk). Inside the chosen cell the
conditional cumulative depth is inverted by bisection (``BISECT`` halvings: the event is
located to 2^-BISECT of the segment; sheets, being jumps, are bracketed exactly), and the
colour is the extinction-weighted mean over the final bracket: volumetric Gaussians weigh
g_i(t*) |bracket|, a sheet inside the bracket its whole jump. Hence: transmittance has no
variance, a single-colour scene has none at all, and the only variance left is the colour
mixing of overlapping kernels of different colours along the ray (plus pixel anti-aliasing).

The walk stops once A exceeds ``A_STOP`` (the rest weighs below exp(-A_STOP) = 4e-18).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .gaussian import TAU_MAX, GaussianRecords, along_ray, neg_log_one_minus, one_minus_exp
from .grid import CandidateGrid

A_STOP = 40.0
BISECT = 20


class Tracer:
    """Gaussian records + candidate grid; traced functions of rays (no numpy inside)."""

    def __init__(self, records: GaussianRecords, grid: CandidateGrid):
        self.rec, self.grid = records, grid
        self.rc = records.truncation

    # ---------------------------------------------------------------- per-cell sums
    def _ray_gaussian(self, i, o, d, active):
        W, mean, sz, pref, colour = self.rec.gather(dr.gather(mi.UInt32, self.grid.items, i,
                                                              active), active)
        return along_ray(W, mean, sz, pref, o, d, self.rc), colour

    def segment_depth(self, start, end, o, d, t0, t1, active=True):
        """Sum of the candidates' optical depths over [t0, t1] (closed form, exact)."""
        def body(i, acc):
            rg, _ = self._ray_gaussian(i, o, d, i < end)
            return i + 1, acc + rg.optical_depth(t0, t1)
        _, acc = dr.while_loop((mi.UInt32(dr.select(active, start, end)), mi.Float(0.0)),
                               lambda i, acc: i < end, body, label="segment_depth")
        return dr.minimum(acc, TAU_MAX)

    def bracket_colour(self, start, end, o, d, lo, hi, active=True):
        """Extinction-weighted colour over a tiny bracket [lo, hi] (see module docstring)."""
        mid, width = 0.5 * (lo + hi), hi - lo

        def body(i, col, wsum):
            rg, c = self._ray_gaussian(i, o, d, i < end)
            wgt = dr.select(rg.sigma > 0, rg.extinction(mid) * width, rg.optical_depth(lo, hi))
            return i + 1, col + c * wgt, wsum + wgt
        _, col, wsum = dr.while_loop((mi.UInt32(dr.select(active, start, end)),
                                      mi.Color3f(0.0), mi.Float(0.0)),
                                     lambda i, col, wsum: i < end, body, label="bracket_colour")
        return dr.select(wsum > 0, col / dr.select(wsum > 0, wsum, 1.0), 0.0)

    # ---------------------------------------------------------------- along a ray
    def depth(self, o, d, tmax, active=True):
        """Total optical depth A(tmax) of rays (shadow rays, absorption-only images)."""
        g = self.grid
        t, t_exit, cell, t_next, t_step, step = g.dda_start(o, d, tmax)
        act = mi.Bool(active) & (t < t_exit)

        def body(act, t, cell, t_next, A):
            start, end = g.cell_range(cell, act)
            t_out = dr.minimum(dr.min(t_next), t_exit)
            A = dr.minimum(A + self.segment_depth(start, end, o, d, t, t_out, act), TAU_MAX)
            cell, t_next = g.dda_advance(cell, t_next, t_step, step)
            act &= (t_out < t_exit) & (A < A_STOP) & g.in_grid(cell)
            return act, t_out, cell, t_next, A
        _, _, _, _, A = dr.while_loop((act, t, cell, t_next, mi.Float(0.0)),
                                      lambda act, *_: act, body, label="depth")
        return A

    def sample_event(self, o, d, tmax, sampler, active=True):
        """One pass: total depth A and a reservoir-chosen event cell.

        Returns (A, chosen, start, end, ta, tb, tau) of the chosen cell segment.
        """
        g = self.grid
        t, t_exit, cell, t_next, t_step, step = g.dda_start(o, d, tmax)
        act = mi.Bool(active) & (t < t_exit)
        z = mi.Float(0.0)
        zu = mi.UInt32(0)

        def body(act, t, cell, t_next, A, Wsum, chosen, s0, s1, ta, tb, tau_k, sampler):
            start, end = g.cell_range(cell, act)
            t_out = dr.minimum(dr.min(t_next), t_exit)
            tau = self.segment_depth(start, end, o, d, t, t_out, act)
            w = dr.exp(-A) * one_minus_exp(tau)
            Wsum += w
            pick = act & (w > 0) & (sampler.next_1d(act) * Wsum < w)
            chosen |= pick
            s0, s1 = dr.select(pick, start, s0), dr.select(pick, end, s1)
            ta, tb, tau_k = dr.select(pick, t, ta), dr.select(pick, t_out, tb), \
                dr.select(pick, tau, tau_k)
            A = dr.minimum(A + tau, TAU_MAX)
            cell, t_next = g.dda_advance(cell, t_next, t_step, step)
            act &= (t_out < t_exit) & (A < A_STOP) & g.in_grid(cell)
            return act, t_out, cell, t_next, A, Wsum, chosen, s0, s1, ta, tb, tau_k, sampler
        state = dr.while_loop((act, t, cell, t_next, z, z, mi.Bool(False), zu, zu, z, z, z,
                               sampler), lambda act, *_: act, body, label="sample_event")
        _, _, _, _, A, _, chosen, s0, s1, ta, tb, tau_k, _ = state
        return A, chosen, s0, s1, ta, tb, tau_k

    def locate(self, start, end, o, d, ta, tb, y, active=True):
        """Bracket [lo, hi] of width (tb - ta) 2^-BISECT where the cell's depth crosses y."""
        def body(k, lo, hi, A_lo):
            mid = 0.5 * (lo + hi)
            dA = self.segment_depth(start, end, o, d, lo, mid, active)
            below = A_lo + dA < y
            return k + 1, dr.select(below, mid, lo), dr.select(below, hi, mid), \
                dr.select(below, A_lo + dA, A_lo)
        _, lo, hi, _ = dr.while_loop((mi.UInt32(0), mi.Float(ta), mi.Float(tb), mi.Float(0.0)),
                                     lambda k, *_: k < BISECT, body, label="locate")
        return lo, hi

    def radiance(self, o, d, tmax, sampler, active=True):
        """(emitted radiance (1 - T) n_rgb(t*), transmittance T) of rays o + t d, t < tmax."""
        A, chosen, s0, s1, ta, tb, tau_k = self.sample_event(o, d, tmax, sampler, active)
        chosen &= mi.Bool(active)
        y = neg_log_one_minus(sampler.next_1d(chosen) * one_minus_exp(tau_k))
        y = dr.minimum(y, tau_k)
        lo, hi = self.locate(s0, s1, o, d, ta, tb, y, chosen)
        col = self.bracket_colour(s0, s1, o, d, lo, hi, chosen)
        T = dr.exp(-A)
        return dr.select(chosen, col * one_minus_exp(A), 0.0), T, 0.5 * (lo + hi), chosen
