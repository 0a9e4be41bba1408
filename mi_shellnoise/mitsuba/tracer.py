"""Exact emission-absorption along rays through a candidate grid (paper Eq. 5-6, docs/MODEL.md s10).

    L = (1 - T) * E[ c(t*) ] + T * L_bg,   T = exp(-A(l)) exactly (closed form),
    t* ~ n_a(x(t)) exp(-A(t)) / (1 - T)     (the first event, conditioned on one before l,
                                             sampled exactly; c(t*): colour of its Gaussian)

This is Eq. 5 rewritten as an expectation: the integrand n_rgb n_a exp(-A) is
(1 - T) p(t) n_rgb(t), and n_rgb(t) is the mean colour of the Gaussian that causes an event at
t (chosen with probability g_i(t) / n_a(t)). Two exact steps:

1. One pass of the 3D-DDA sums the closed-form optical depth tau_k of every cell segment (the
   exact sum of its candidates' truncated erf differences; sheets are jumps) and picks the
   event cell k with probability exp(-A_k)(1 - exp(-tau_k)) / (1 - T) by weighted reservoir
   sampling (one uniform per cell, no second walk).
2. Inside the chosen cell, ``sample_in_cell`` draws the first event of the superposition of
   the candidates' independent event processes, conditioned on at least one (no root finding:
   each Gaussian's own closed form is inverted with erf^-1; a sheet fires at its plane).

3. The colour returned is E[colour | event at t*] = n_rgb(t*) over the cell's volumetric
   candidates (a sheet's own colour when the event is on a sheet): Rao-Blackwellization of
   which overlapping Gaussian fired.

So transmittance has no variance, a single-colour scene has none at all, and the only variance
left is where the event falls along the ray (plus pixel anti-aliasing). Random numbers inside
the loops come from the project's counter-based hash keyed per lane (``streams``: every
stream's key and counters named there).

The walk stops once A exceeds ``A_STOP`` (what is left weighs below exp(-A_STOP) = 4e-18).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .gaussian import (INV_SQRT_2PI, NESTED_MODE, ROW, SQRT2, TAU_MAX, GaussianRecords,
                       _line_form, _whitened, along_ray, neg_log_one_minus, one_minus_exp,
                       segment_depth)
from .grid import CandidateGrid
from .streams import IN_CELL, lane_key, uniform, walk_key  # noqa: F401 (lane_key: importers)

NO_SKIP = 0xFFFFFFFF     # no record to skip (a ray that does not leave a sheet)

A_STOP = 40.0
QUEUE_LANES = 4096  # persistent lanes of ``transmittance_queue`` (1024 to 32768 measured alike
                    # on this 2-core CPU, 65536 lost the gain: lanes that find no ray idle)
EVENTS = 1          # events per camera ray and walk (see docs/REFERENCE.md: 4 quarter the
                    # colour variance at pixel centres, but pixel anti-aliasing dominates
                    # real renders: fur bunny 2x time for 8% less error)


def past_cell(logT, tau, lrr, key, n, active):
    """log of the running transmittance estimate after a cell of optical depth ``tau``, with
    ``Tracer.transmittance``'s Russian roulette (``lrr``: log of its threshold, per lane; None:
    none): below the threshold, go on carrying it with probability T / t_rr (uniform ``n`` of
    the lane's ``key``), else stop at 0."""
    logT = dr.select(active, logT - tau, logT)
    if lrr is not None:
        low = active & (logT < lrr)
        survive = uniform(key, n) < dr.exp(logT - lrr)
        logT = dr.select(low, dr.select(survive, lrr, -dr.inf), logT)
    return logT


class Tracer:
    """Gaussian records + candidate grid; traced functions of rays (no numpy inside)."""

    def __init__(self, records: GaussianRecords, grid: CandidateGrid):
        self.rec, self.grid = records, grid
        self.rc = records.truncation

    # ---------------------------------------------------------------- per-cell sums
    def skip_id(self, skip, active=True):
        """The uid of record ``skip`` (a UInt32 record index, or ``NO_SKIP``: none), which
        the walks compare with their candidates' (a Gaussian has one record per region it
        reaches: the uid is the same in each); None stays None."""
        if skip is None:
            return None
        on = mi.Bool(active) & (mi.UInt32(skip) != NO_SKIP)
        lo, hi = self.rec.uid_of(skip, on)
        return dr.select(on, lo, NO_SKIP), dr.select(on, hi, NO_SKIP)

    def _gather(self, i, active, skip, colour):
        """(record index, W, mean, sz, pref, colour) of list entry i; a record whose uid is
        ``skip``'s (the sheet a ray leaves: ignored) has pref 0."""
        gid = dr.gather(mi.UInt32, self.grid.items, i, active)
        if skip is None:
            return (gid, *self.rec.gather(gid, active, colour=colour))
        W, mean, sz, pref, c, (lo, hi) = self.rec.gather(gid, active, colour=colour, uid=True)
        pref = dr.select((lo == skip[0]) & (hi == skip[1]), 0.0, pref)
        return gid, W, mean, sz, pref, c

    def _ray_gaussian(self, i, o, d, active, skip=None):
        _, W, mean, sz, pref, colour = self._gather(i, active, skip, True)
        return along_ray(W, mean, sz, pref, o, d, self.rc), colour

    def _segment(self, i, o, d, t0, t1, active, skip=None):
        """Optical depth over [t0, t1] of list entry i (``gaussian.segment_depth``)."""
        _, W, mean, sz, pref, _ = self._gather(i, active, skip, False)
        return segment_depth(W, mean, sz, pref, o, d, t0, t1, self.rc, active)

    def segment_depth(self, start, end, o, d, t0, t1, active=True, skip=None):
        """Sum of the candidates' optical depths over [t0, t1] (closed form, exact)."""
        def body(i, acc):
            act = i < end
            return i + 1, acc + self._segment(i, o, d, t0, t1, act, skip)
        _, acc = dr.while_loop((mi.UInt32(dr.select(active, start, end)), mi.Float(0.0)),
                               lambda i, acc: i < end, body, label="segment_depth")
        return dr.minimum(acc, TAU_MAX)

    def sample_in_cell(self, start, end, o, d, ta, tb, key, active=True, skip=None):
        """Exact first event inside [ta, tb] given that there is one, and who caused it.

        The candidates are independent Poisson processes of events (their extinctions add):
        the first event is the earliest of their first events. Conditioned on at least one,
        the first candidate J to fire has P(J = j) proportional to exp(-S_j)(1 - exp(-tau_j))
        (S_j: depth of the candidates before j), chosen by weighted reservoir sampling; each
        candidate after J fires independently with probability 1 - exp(-tau_i). A firing
        candidate's time inverts its own closed form: erf^-1 (a sheet fires at its plane).
        One loop over the cell's candidates; returns (t*, colour of the Gaussian at t*, its
        record index).
        """
        rc2 = self.rc * self.rc

        def body(i, S, Wsum, t_min, col, gid):
            act = i < end
            g_i, W, mean, sz, pref, _ = self._gather(i, act, skip, False)
            wh = _whitened(W, mean, sz, o, d)

            def meets(i, S, Wsum, t_min, col, gid, g_i, pref, *wh):
                """A candidate whose support the line meets (the others leave the state as
                it is: tau = 0, it cannot fire; a real branch, ``dr.if_stmt``)."""
                rg = _line_form(pref, *wh, self.rc)
                tau = rg.optical_depth(ta, tb)
                p = one_minus_exp(tau)
                w = dr.exp(-S) * p
                Wsum += w
                n = 3 * (i - start) + IN_CELL      # (streams: apart from the cells')
                first = (w > 0) & (uniform(key, n) * Wsum < w)
                fires = first | (uniform(key, n + 1) < p)
                # time of this candidate's first event given that it fires in [ta, tb]
                y = dr.minimum(neg_log_one_minus(uniform(key, n + 2) * p), tau)
                ua = rg.u(ta)
                v = dr.clip(dr.erf(ua) + 2.0 * y / dr.maximum(rg.line, 1e-30), -1.0, 1.0)
                ti = dr.select(rg.sigma > 0, rg.t_c + rg.sigma * SQRT2 * dr.erfinv(v), rg.t_c)
                ti = dr.clip(ti, ta, tb)
                take = first | (fires & (ti < t_min))
                t_min = dr.select(take, ti, t_min)
                col = dr.select(take, self.rec.colour_of(g_i), col)
                gid = dr.select(take, g_i, gid)
                return i, dr.minimum(S + tau, TAU_MAX), Wsum, t_min, col, gid
            _, S, Wsum, t_min, col, gid = dr.if_stmt(
                (i, S, Wsum, t_min, col, gid, g_i, pref, *wh), act & (wh[2] < rc2),
                meets, lambda *s: s[:6], label="sample_in_cell_meets", mode=NESTED_MODE)
            return i + 1, S, Wsum, t_min, col, gid
        state = dr.while_loop((mi.UInt32(dr.select(active, start, end)), mi.Float(0.0),
                               mi.Float(0.0), mi.Float(dr.inf), mi.Color3f(0.0), mi.UInt32(0)),
                              lambda i, *_: i < end, body, label="sample_in_cell")
        _, _, _, t_min, col, gid = state
        return t_min, col, gid

    def colour_at(self, start, end, o, d, t, fallback, active=True, skip=None):
        """n_rgb at o + t d from the cell's volumetric candidates: E[colour | event at t]
        (Rao-Blackwell: removes the variance of which overlapping Gaussian fired). Where none
        has density (the event was on a sheet), ``fallback``: that sheet's colour."""
        def body(i, col, wsum):
            rg, c = self._ray_gaussian(i, o, d, i < end, skip)
            g = rg.extinction(t)
            return i + 1, col + g * c, wsum + g
        _, col, wsum = dr.while_loop((mi.UInt32(dr.select(active, start, end)), mi.Color3f(0.0),
                                      mi.Float(0.0)), lambda i, *_: i < end, body,
                                     label="colour_at")
        return dr.select(wsum > 0, col / dr.select(wsum > 0, wsum, 1.0), fallback)

    def noise_at(self, x, active=True):
        """(n_a(x), n_rgb(x)) at points: the candidates of x's cell (Eq. 2; sheets: 0)."""
        g = self.grid
        cell = mi.Vector3i(dr.floor((x - g.d_lo) * g.d_inv_cell))
        inside = mi.Bool(active) & g.in_grid(cell)
        start, end = g.cell_range(dr.clip(cell, 0, g.d_res - 1), inside)
        end = dr.select(inside, end, start)
        rc2 = self.rc * self.rc

        def body(i, na, col):
            act = i < end
            gid = dr.gather(mi.UInt32, g.items, i, act)
            W, mean, sz, pref, c = self.rec.gather(gid, act)
            q = W @ (x - mean)
            vol = sz > 0
            szs = dr.select(vol, sz, 1.0)
            r2 = dr.square(q.x) + dr.square(q.y) + dr.square(q.z / szs)
            val = dr.select(vol & (r2 < rc2), pref * INV_SQRT_2PI / szs * dr.exp(-0.5 * r2), 0.0)
            return i + 1, na + val, col + val * c
        _, na, col = dr.while_loop((mi.UInt32(start), mi.Float(0.0), mi.Color3f(0.0)),
                                   lambda i, *_: i < end, body, label="noise_at")
        return na, dr.select(na > 0, col / dr.select(na > 0, na, 1.0), 0.0)

    # ---------------------------------------------------------------- along a ray
    # Every walk takes ``skip`` as a record index (``NO_SKIP``: none) and compares uids
    # (``skip_id``). With ``checked``, a walk also returns the lanes that met a brick that
    # is not resident (``pool.PagedGrid``): their values are to be thrown away and the walk
    # run again once the brick is there. Such a lane walks on, reading missing bricks as
    # empty, so that every region the rest of its ray crosses is asked for in one pass, or
    # stops there where the pool is short of room (``PagedGrid.lookahead``: its nearest
    # missing region is then the one it asks for).
    def depth(self, o, d, tmax, active=True, skip=None, checked=False):
        """Total optical depth A(tmax) of rays (shadow rays, absorption-only images)."""
        g = self.grid
        skip = self.skip_id(skip, active)
        t, t_exit, cell, t_next, t_step, step = g.dda_start(o, d, tmax)
        act = mi.Bool(active) & (t < t_exit)

        def body(act, t, cell, t_next, A, flt):
            start, end, t_out, cell_n, t_next, miss = g.enter_checked(
                cell, t_next, t_step, step, t_exit, act)
            flt |= miss
            act &= self.grid.go_on(miss)
            A = dr.minimum(A + self.segment_depth(start, end, o, d, t, t_out, act, skip),
                           TAU_MAX)
            cell = cell_n
            act &= (t_out < t_exit) & (A < A_STOP) & g.in_grid(cell)
            return act, t_out, cell, t_next, A, flt
        state = dr.while_loop((act, t, cell, t_next, mi.Float(0.0), mi.Bool(False)),
                              lambda act, *_: act, body, label="depth")
        return (state[4], state[5]) if checked else state[4]

    def transmittance(self, o, d, tmax, key, active=True, skip=None, log_rr=None,
                      checked=False):
        """Unbiased estimate of T = exp(-A(tmax)): the closed-form walk of ``depth``, with
        Russian roulette once the running estimate falls below ``exp(log_rr)`` (a Float, per
        lane; None or -inf: no roulette, the closed form itself). Roulette after a cell whose
        estimate T_run < t_rr: continue with probability q = T_run / t_rr, then carry t_rr
        (T_run / q), else stop at 0. Each step keeps the expectation and the attenuation
        still to come is deterministic, so E[estimate] = T exactly; a ray deep in the fur stops
        after a few cells with probability 1 - T_run / t_rr instead of walking out of it.
        The estimate is exact where T >= t_rr (at most one roulette step from t_rr)."""
        g = self.grid
        skip = self.skip_id(skip, active)
        t, t_exit, cell, t_next, t_step, step = g.dda_start(o, d, tmax)
        act = mi.Bool(active) & (t < t_exit)
        lrr = None if log_rr is None else mi.Float(log_rr)

        def body(act, t, cell, t_next, logT, n, flt):
            start, end, t_out, cell_n, t_next, miss = g.enter_checked(
                cell, t_next, t_step, step, t_exit, act)
            flt |= miss
            act &= self.grid.go_on(miss)
            tau = self.segment_depth(start, end, o, d, t, t_out, act, skip)
            logT = past_cell(logT, tau, lrr, key, n, act)
            act &= (t_out < t_exit) & (logT > -A_STOP) & g.in_grid(cell_n)
            return act, t_out, cell_n, t_next, logT, n + 1, flt
        state = dr.while_loop((act, t, cell, t_next, mi.Float(0.0), mi.UInt32(0),
                               mi.Bool(False)), lambda act, *_: act, body,
                              label="transmittance")
        T = dr.exp(state[4])
        return (T, state[6]) if checked else T

    def transmittance_queue(self, o, d, tmax, key, skip, log_rr=None, lanes=None,
                            checked=False):
        """``transmittance`` of a batch of rays (arrays of one width M: o, d, tmax, key, skip,
        log_rr a Float per ray or None), walked by persistent lanes: ``lanes`` lanes each take
        the next ray from a shared counter (``dr.scatter_inc``) when theirs ends, and a lane
        moves to its next cell as soon as its list ends (one flat loop: no lane waits for its
        packet's longest list or longest ray). Each ray's walk, sums and roulette numbers are
        those of ``transmittance`` (same cells, same candidates in the same order, same
        uniforms), so the estimates are the same. With ``checked``: (T, rays that met a
        missing brick)."""
        g = self.grid
        m = dr.width(o)
        out = dr.zeros(mi.Float, m)
        faults = dr.zeros(mi.Bool, m)
        if m == 0:
            return (out, faults) if checked else out
        if lanes is None:     # a GPU wants a thread per ray (untested here: no GPU)
            lanes = QUEUE_LANES if dr.backend_v(mi.Float) == dr.JitBackend.LLVM else m
        lanes = min(m, lanes)
        counter = dr.zeros(mi.UInt32, 1)
        rr = log_rr is not None
        M = dr.opaque(mi.UInt32, m)       # not a literal: one kernel for every batch size
        zero_u, zero_f = mi.UInt32(0), mi.Float(0.0)

        def fetch(*state):
            """The lane takes the next ray: its walk set up at its first cell (traced in the
            branch of the lanes that need one)."""
            idx = dr.scatter_inc(counter, mi.UInt32(0))
            ok = idx < M
            oo = dr.gather(mi.Point3f, o, idx, ok)
            dd = dr.gather(mi.Vector3f, d, idx, ok)
            t, t_exit, cell, t_next, t_step, step = g.dda_start(
                oo, dd, dr.gather(mi.Float, tmax, idx, ok))
            live = ok & (t < t_exit)
            start, end, t_out, cell_n, t_next, miss = g.enter_checked(
                cell, t_next, t_step, step, t_exit, live)
            sk = self.skip_id(dr.gather(mi.UInt32, skip, idx, ok), ok)
            return (ok, idx, live & g.go_on(miss), oo, dd, t, t_exit, t_out, cell_n, t_next,
                    t_step, step, start, end, zero_f, zero_f, zero_u,
                    dr.gather(mi.UInt32, key, idx, ok), sk,
                    dr.gather(mi.Float, log_rr, idx, ok) if rr else zero_f, miss)

        def move(t, t_out, i, end, cell_n, t_next, t_step, step, t_exit):
            """On to the next cell (traced in the branch of the lanes that step)."""
            s2, e2, to2, cn2, tn2, miss = g.enter_checked(cell_n, t_next, t_step, step, t_exit,
                                                          True)
            return t_out, to2, s2, e2, cn2, tn2, t_step, step, t_exit, miss

        def body(ok, idx, live, oo, dd, t, t_exit, t_out, cell_n, t_next, t_step, step, i,
                 end, tau, logT, n, k, sk, lrr, flt):
            # a lane at the end of its cell's list closes the cell and steps on, then (in the
            # same step) takes a candidate of its cell: a step per candidate or empty cell
            fin = live & (i >= end)
            logT = past_cell(logT, dr.minimum(tau, TAU_MAX), lrr if rr else None, k, n, fin)
            n = dr.select(fin, n + 1, n)
            tau = dr.select(fin, 0.0, tau)
            live &= ~fin | ((t_out < t_exit) & (logT > -A_STOP) & g.in_grid(cell_n))
            mv = fin & live
            # stepping on and fetching a ray are real branches (``dr.if_stmt``), taken only
            # when some lane of the packet needs them
            t, t_out, i, end, cell_n, t_next, _, _, _, miss = dr.if_stmt(
                (t, t_out, i, end, cell_n, t_next, t_step, step, t_exit), mv, move,
                lambda *s: (*s, mi.Bool(False)), label="queue_move", mode=NESTED_MODE)
            flt |= miss & mv
            live &= self.grid.go_on(miss & mv)
            has = live & (i < end)
            tau = dr.select(has, tau + self._segment(i, oo, dd, t, t_out, has, sk), tau)
            i = dr.select(has, i + 1, i)
            done = ok & ~live                         # the ray is through: next one
            dr.scatter(out, dr.exp(logT), idx, done & (idx < M))
            if checked:
                dr.scatter(faults, flt, idx, done & (idx < M))
            state = (ok, idx, live, oo, dd, t, t_exit, t_out, cell_n, t_next, t_step, step, i,
                     end, tau, logT, n, k, sk, lrr, flt)
            return dr.if_stmt(state, done, fetch, lambda *s: s, label="queue_fetch",
                              mode=NESTED_MODE)
        # every lane starts without a ray (idx = M): its first iteration fetches one
        z3f, z3i = mi.Vector3f(0.0), mi.Vector3i(0)
        init = (dr.full(mi.Bool, True, lanes), dr.zeros(mi.UInt32, lanes) + M,
                dr.full(mi.Bool, False, lanes), mi.Point3f(z3f), mi.Vector3f(z3f), zero_f,
                zero_f, zero_f, z3i, mi.Vector3f(z3f), mi.Vector3f(z3f), z3i, zero_u, zero_u,
                zero_f, zero_f, zero_u, zero_u, (zero_u, zero_u), zero_f, mi.Bool(False))
        dr.while_loop(init, lambda ok, *_: ok, body, label="transmittance_queue")
        return (out, faults) if checked else out

    def segment_event(self, o, d, tmax, key, closed, analog, skip=None, checked=False):
        """The event cell of a segment, per lane: ``sample_event``'s on lanes ``closed`` (the
        closed form, an event forced), the analog free flight's on lanes ``analog``. Both
        visit the same cells, sum the same depths and draw the cell's decision from uniform n
        of the lane's key, so one loop does either per lane (a path tracer's packet holds
        both kinds of segments; two loops would each run with part of its lanes). Returns
        (A: 0 on analog lanes, pick (event, start, end, ta, tb) for ``event_in``).

        The analog free flight (exact probabilities, no conditioning): an event falls in cell
        k, of closed-form depth tau_k, with probability 1 - exp(-tau_k) given none before,
        so P(event in k) = exp(-A_k)(1 - exp(-tau_k)) and P(none before tmax) = T, as the
        reservoir gives conditioned on one; it stops at the event cell, inside which the
        event is the cell's first given one there (memorylessness of the event process).

        One flat loop: a lane whose cell list ends closes the cell (its decision) and steps
        on, then takes a candidate of its new cell, in the same step."""
        g = self.grid
        active = mi.Bool(closed) | analog
        skip = self.skip_id(skip, active)
        t, t_exit, cell, t_next, t_step, step = g.dda_start(o, d, tmax)
        act = active & (t < t_exit)
        start, end, t_out, cell_n, t_next, miss0 = g.enter_checked(cell, t_next, t_step, step,
                                                                   t_exit, act)
        z, zu = mi.Float(0.0), mi.UInt32(0)

        def move(t, t_out, start, end, cell_n, t_next, n):
            """On to the next cell with candidates: an empty cell on the way would only count
            (its depth is 0: no event, no pick, A unchanged), so it is passed here, counted
            in n, unless the walk ends in it (missing bricks on the way are reported)."""
            s2, e2, to2, cn2, tn2, m2 = g.enter_checked(cell_n, t_next, t_step, step, t_exit,
                                                        True)

            def empty(t, s2, e2, to2, cn2, tn2, n, m2):
                return (s2 == e2) & (to2 < t_exit) & g.in_grid(cn2)

            def past(t, s2, e2, to2, cn2, tn2, n, m2):
                s3, e3, to3, cn3, tn3, m3 = g.enter_checked(cn2, tn2, t_step, step, t_exit,
                                                            True)
                return to2, s3, e3, to3, cn3, tn3, n + 1, m2 | m3
            t, s2, e2, to2, cn2, tn2, n, m2 = dr.while_loop(
                (t_out, s2, e2, to2, cn2, tn2, n, m2), empty, past,
                label="segment_event_skip", mode=NESTED_MODE)
            return t, to2, s2, e2, cn2, tn2, n, m2

        def body(act, t, t_out, cell_n, t_next, start, i, end, tau, A, Wsum, n, chosen, s0,
                 s1, ta, tb, flt):
            fin = act & (i >= end)
            tau = dr.minimum(tau, TAU_MAX)
            u = uniform(key, n)
            w = dr.exp(-A) * one_minus_exp(tau)
            Wsum = dr.select(fin & ~analog, Wsum + w, Wsum)
            take = dr.select(analog, (tau > 0) & (u < one_minus_exp(tau)),
                             (w > 0) & (u * Wsum < w)) & fin
            chosen |= take
            s0, s1 = dr.select(take, start, s0), dr.select(take, end, s1)
            ta, tb = dr.select(take, t, ta), dr.select(take, t_out, tb)
            A = dr.select(fin & ~analog, dr.minimum(A + tau, TAU_MAX), A)
            n = dr.select(fin, n + 1, n)
            tau = dr.select(fin, 0.0, tau)
            act &= ~fin | ((t_out < t_exit) & g.in_grid(cell_n)
                           & dr.select(analog, ~take, A < A_STOP))
            mv = fin & act
            t, t_out, start, end, cell_n, t_next, n, miss = dr.if_stmt(
                (t, t_out, start, end, cell_n, t_next, n), mv, move,
                lambda *s: (*s, mi.Bool(False)), label="segment_event_move", mode=NESTED_MODE)
            flt |= miss & mv
            act &= g.go_on(miss & mv)
            i = dr.select(mv, start, i)
            has = act & (i < end)
            tau = dr.select(has, tau + self._segment(i, o, d, t, t_out, has, skip), tau)
            i = dr.select(has, i + 1, i)
            return (act, t, t_out, cell_n, t_next, start, i, end, tau, A, Wsum, n, chosen, s0,
                    s1, ta, tb, flt)
        state = dr.while_loop((act & g.go_on(miss0), t, t_out, cell_n, t_next, start,
                               mi.UInt32(start),
                               end, z, z, z, zu, mi.Bool(False), zu, zu, z, z, miss0),
                              lambda act, *_: act, body, label="segment_event")
        if checked:
            return state[9], tuple(state[12:17]), state[17]
        return state[9], tuple(state[12:17])

    def sample_event(self, o, d, tmax, key, active=True, skip=None, events=1, checked=False):
        """One walk: total depth A and ``events`` independent reservoir-chosen event cells.

        Returns (A, [(chosen, start, end, ta, tb) per event]) (and the faulted lanes).
        """
        g = self.grid
        skip = self.skip_id(skip, active)
        t, t_exit, cell, t_next, t_step, step = g.dda_start(o, d, tmax)
        act = mi.Bool(active) & (t < t_exit)
        z = mi.Float(0.0)
        zu = mi.UInt32(0)

        def body(act, t, cell, t_next, A, Wsum, n, picks, flt):
            start, end, t_out, cell_n, t_next_n, miss = g.enter_checked(
                cell, t_next, t_step, step, t_exit, act)
            flt |= miss
            act &= self.grid.go_on(miss)
            tau = self.segment_depth(start, end, o, d, t, t_out, act, skip)
            w = dr.exp(-A) * one_minus_exp(tau)
            Wsum += w
            new = []
            for k, (chosen, s0, s1, ta, tb) in enumerate(picks):
                pick = act & (w > 0) & (uniform(key, n * events + k) * Wsum < w)
                new.append((chosen | pick, dr.select(pick, start, s0), dr.select(pick, end, s1),
                            dr.select(pick, t, ta), dr.select(pick, t_out, tb)))
            A = dr.minimum(A + tau, TAU_MAX)
            cell, t_next = cell_n, t_next_n
            act &= (t_out < t_exit) & (A < A_STOP) & g.in_grid(cell)
            return act, t_out, cell, t_next, A, Wsum, n + 1, new, flt
        picks = [(mi.Bool(False), zu, zu, z, z) for _ in range(events)]
        state = dr.while_loop((act, t, cell, t_next, z, z, mi.UInt32(0), picks, mi.Bool(False)),
                              lambda act, *_: act, body, label="sample_event")
        if checked:
            return state[4], state[7], state[8]
        return state[4], state[7]

    def first_event(self, o, d, tmax, key, active=True, skip=None, checked=False):
        """Exact first event of rays conditioned on one before tmax: (A, event exists, t*,
        colour and record index of the Gaussian that caused it) (and the faulted lanes)."""
        A, picks, flt = self.sample_event(o, d, tmax, key, active, skip, checked=True)
        chosen, t_ev, col, gid = self.event_in(picks[0], o, d, key, active, skip)
        return (A, chosen, t_ev, col, gid, flt) if checked else (A, chosen, t_ev, col, gid)

    def event_in(self, pick, o, d, key, active, skip=None):
        """The event inside a walk's chosen cell (``pick`` of ``sample_event`` or
        ``segment_event``): (event exists, t*, E[colour | event at t*], record index of the
        Gaussian that caused it), drawn from the lane's ``key``."""
        chosen, s0, s1, ta, tb = pick
        chosen &= mi.Bool(active)
        skip = self.skip_id(skip, chosen)
        t_ev, col, gid = self.sample_in_cell(s0, s1, o, d, ta, tb, key, chosen, skip)
        if not self.rec.one_colour:        # (one colour: E[colour | event] is that colour)
            sheet = self.rec.gather(gid, chosen)[2] == 0
            col = self.colour_at(s0, s1, o, d, t_ev, col, chosen & ~sheet, skip)
        return chosen, t_ev, col, gid

    def radiance(self, o, d, tmax, sampler_or_key, active=True, events=EVENTS,
                 checked=False):
        """(emitted radiance (1 - T) n_rgb(t*), transmittance T, t*, event) of rays o + t d
        (and the faulted lanes); the colour is the mean over ``events`` independent events
        drawn in the same walk. ``sampler_or_key``: a Mitsuba sampler (the lane's key drawn
        from it) or the keys themselves."""
        key = sampler_or_key if isinstance(sampler_or_key, mi.UInt32) else \
            lane_key(sampler_or_key, active)
        A, picks, flt = self.sample_event(o, d, tmax, key, active, None, events, checked=True)
        col = mi.Color3f(0.0)
        for k, pick in enumerate(picks):
            chosen, t_ev, c, _ = self.event_in(pick, o, d, walk_key(key, k), active)
            col += dr.select(chosen, c, 0.0)
        out = col * (one_minus_exp(A) / events), dr.exp(-A), t_ev, chosen
        return (*out, flt) if checked else out

    # ---------------------------------------------------------------- one record
    def is_sheet(self, gid, active=True):
        """Whether record ``gid`` is a sheet (sz = 0)."""
        return dr.gather(mi.Float, self.rec.geom, mi.UInt32(gid) * ROW + 12, active) == 0

    def axis(self, gid, active=True):
        """Long axis of record ``gid`` (the records must hold axes: ``with_axis``)."""
        return dr.gather(mi.Vector3f, self.rec.axis, gid, active)

    def line_depth(self, gid, o, d, active=True):
        """Optical depth of record ``gid`` alone along the whole line o + t d (closed form;
        a sheet's depth through its thin slab)."""
        W, mean, sz, pref, _ = self.rec.gather(gid, active)
        rg = along_ray(W, mean, sz, pref, o, d, self.rc)
        return rg.optical_depth(mi.Float(-dr.inf), mi.Float(dr.inf))
