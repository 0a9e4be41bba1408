"""The path tracer's cheaper unbiased walks against the float64 closed form: the roulette
transmittance (``Tracer.transmittance``) has the exact mean and is the closed form itself
where T >= t_rr; the analog free flight (``Tracer.segment_event``'s analog lanes) puts its first event before
any distance t with probability exactly 1 - exp(-A(t)). Each ray is traced R times with
independent keys; the checks are z-scores against the model's own optical depths."""
import math

import numpy as np
import pytest

import mi_shellnoise.mitsuba  # noqa: F401  (libLLVM before the LLVM backend starts)
import drjit as dr
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")

from mi_shellnoise.model.gaussian import GaussianSet, optical_depth  # noqa: E402
from mi_shellnoise.mitsuba import hashing  # noqa: E402
from mi_shellnoise.mitsuba.data import build_tracer  # noqa: E402

M, R = 120, 300             # rays, repeats of each


def cluster(seed=0, n=40):
    rng = np.random.default_rng(seed)
    return GaussianSet(rng.normal(0, 0.25, (n, 3)), np.linalg.qr(rng.normal(size=(n, 3, 3)))[0],
                       rng.uniform(0.05, 0.15, (n, 3)), rng.uniform(0.05, 0.3, n),
                       rng.uniform(0, 1, (n, 3)))


def rays(seed=1):
    """M rays from the -x side through the cluster at random heights: T from ~1 to ~0."""
    rng = np.random.default_rng(seed)
    o = np.column_stack([np.full(M, -2.0), rng.uniform(-0.6, 0.6, (M, 2))])
    tgt = np.column_stack([np.full(M, 2.0), rng.uniform(-0.6, 0.6, (M, 2))])
    d = tgt - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def lanes(o, d):
    """Each ray R times (ray-major), one independent key per lane."""
    O = np.repeat(o, R, axis=0).astype(np.float32)
    D = np.repeat(d, R, axis=0).astype(np.float32)
    key = hashing.pcg(dr.arange(mi.UInt32, M * R) * 0x9E3779B9 + 12345)
    return mi.Point3f(*O.T), mi.Vector3f(*D.T), key


@pytest.mark.parametrize("t_rr", [0.3, 0.75])     # 0.75: shellnoise_path's default
def test_roulette_transmittance_is_unbiased_and_exact_above_threshold(t_rr):
    gs = cluster()
    tr = build_tracer(gs)
    o, d = rays()
    T = np.exp(-np.array([optical_depth(gs, o[i], d[i], 0.0, np.inf).sum() for i in range(M)]))
    assert T.min() < 0.01 and T.max() > 0.9 and np.sum(T < t_rr) > M // 4   # a fair spread
    O, D, key = lanes(o, d)
    est = np.array(tr.transmittance(O, D, mi.Float(np.inf), key, True, None,
                                    mi.Float(math.log(t_rr)))).reshape(M, R)
    assert np.all(np.isfinite(est)) and est.min() >= 0
    # exact where the running estimate never fell below t_rr
    hi = T > 1.01 * t_rr
    assert np.allclose(est[hi], T[hi, None], rtol=2e-4, atol=1e-6)
    # unbiased below: per ray and over all rays, z-scores against the closed form (an
    # estimate in [0, t_rr] with mean T has variance at most T t_rr: the bound is the scale)
    # (rays with T >= 0.01: each then has >= 10 expected non-zero estimates, a z-score
    # makes sense; the rest only must stay in range)
    assert np.all(est[T < 0.99 * t_rr] <= t_rr * (1 + 1e-5))
    lo = (T < 0.99 * t_rr) & (T > 0.01)
    assert np.sum(lo) > 10
    m, se = est.mean(1), np.sqrt(T * t_rr / R)
    z = (m - T)[lo] / se[lo]
    assert np.abs(z).max() < 5.0, np.abs(z).max()
    z_all = (m - T)[lo].sum() / np.sqrt(np.sum(se[lo] ** 2))
    assert abs(z_all) < 4.0, z_all
    # and the roulette does stop walks: most deep rays return 0
    deep = T < t_rr / 3
    assert np.mean(est[deep] == 0) > 0.5
    # no roulette: the closed form itself
    exact = np.array(tr.transmittance(O, D, mi.Float(np.inf), key)).reshape(M, R)
    assert np.allclose(exact, T[:, None], rtol=2e-4, atol=1e-6)


def test_free_flight_event_probabilities_are_the_closed_form():
    """``Tracer.segment_event``'s analog lanes put the first event in [0, t] with probability
    1 - exp(-A(t)) of the float64 model (whole rays and their halves)."""
    gs = cluster()
    tr = build_tracer(gs)
    o, d = rays()
    # a split distance per ray: the plane x = 0 (the cluster's middle)
    t_half = -o[:, 0] / d[:, 0]
    A = np.array([optical_depth(gs, o[i], d[i], 0.0, np.inf).sum() for i in range(M)])
    Ah = np.array([optical_depth(gs, o[i], d[i], 0.0, t_half[i]).sum() for i in range(M)])
    O, D, key = lanes(o, d)
    _, pick = tr.segment_event(O, D, mi.Float(np.inf), key, False, mi.Bool(True))
    ev, t_ev, col, gid = tr.event_in(pick, O, D, key, True)
    ev = np.array(ev).reshape(M, R)
    t_ev = np.array(t_ev).reshape(M, R)
    assert np.all(np.isfinite(t_ev[ev]))
    for p_model, hits in ((1 - np.exp(-A), ev), (1 - np.exp(-Ah), ev & (t_ev < t_half[:, None]))):
        p = hits.mean(1)
        se = np.sqrt(np.maximum(p_model * (1 - p_model), 1e-4) / R)
        z = (p - p_model) / se
        assert np.abs(z).max() < 5.0, np.abs(z).max()
        assert abs((p - p_model).sum() / np.sqrt(np.sum(se ** 2))) < 4.0
    assert (1 - np.exp(-A)).min() < 0.1 and (1 - np.exp(-A)).max() > 0.99


def finite_and_skipping(n, seed):
    """Per-ray tmax (infinite or finite) and skipped Gaussian (none, 3 or 7)."""
    rng = np.random.default_rng(seed)
    tmax = mi.Float(rng.choice([np.inf, 1.5, 3.0], n).astype(np.float32))
    skip = mi.UInt32(rng.choice([0xFFFFFFFF, 3, 7], n).astype(np.uint32))
    return rng, tmax, skip


@pytest.mark.parametrize("lanes_", [16, 200, None])
def test_queue_transmittance_is_the_nested_walk(lanes_):
    """``Tracer.transmittance_queue`` (persistent lanes pulling rays from a counter, one flat
    loop) returns what ``Tracer.transmittance`` returns for every ray: the same cells, sums
    and roulette numbers. Also with a skipped Gaussian per ray, finite distances, per-ray
    roulette thresholds (-inf: none), and fewer lanes than rays; an empty batch is empty."""
    gs = cluster()
    tr = build_tracer(gs)
    o, d = rays()
    O, D, key = lanes(o, d)
    n = M * R
    rng, tmax, skip = finite_and_skipping(n, 4)
    lrr = mi.Float(rng.choice([-np.inf, math.log(0.3), math.log(0.75)], n).astype(np.float32))
    a = np.array(tr.transmittance(O, D, tmax, key, True, skip, lrr))
    b = np.array(tr.transmittance_queue(O, D, tmax, key, skip, lrr, lanes=lanes_))
    assert np.isfinite(b).all() and 0.05 < np.mean(b == 0) < 0.9     # roulette did stop walks
    assert np.array_equal(a, b)
    # closed form (no roulette at all)
    c = np.array(tr.transmittance_queue(O, D, tmax, key, skip, None, lanes=lanes_))
    assert np.array_equal(c, np.array(tr.transmittance(O, D, tmax, key, True, skip)))
    empty = tr.transmittance_queue(mi.Point3f(), mi.Vector3f(), mi.Float(), mi.UInt32(),
                                   mi.UInt32())
    assert dr.width(empty) == 0


def test_segment_event_walks_closed_and_analog_lanes_in_one_loop():
    """``Tracer.segment_event`` walks closed-form lanes and analog ones in one loop, also with
    skipped Gaussians and finite tmax: the closed-form lanes' pick and A are
    ``sample_event``'s to the last bit; the analog lanes (A = 0) fire before their tmax with
    the float64 model's probability 1 - exp(-A(tmax)) (the skipped Gaussian left out: a
    z-score over every analog lane, which a wrong event probability fails), and are the
    analog lanes of a batch of analog lanes alone (no lane's kind changes another's)."""
    gs = cluster()
    tr = build_tracer(gs)
    o, d = rays()
    O, D, key = lanes(o, d)
    n = M * R
    rng, tmax, skip = finite_and_skipping(n, 7)
    kind = rng.integers(0, 3, n)                      # 0 closed, 1 analog, 2 neither
    closed, analog = mi.Bool(kind == 0), mi.Bool(kind == 1)
    A, pick = tr.segment_event(O, D, tmax, key, closed, analog, skip)
    A0, picks = tr.sample_event(O, D, tmax, key, closed, skip)
    _, alone = tr.segment_event(O, D, tmax, key, False, analog, skip)
    A = np.array(A)
    assert np.array_equal(A[kind == 0], np.array(A0)[kind == 0]) and not A[kind != 0].any()
    for got, c, f in zip(pick, picks[0], alone):
        got, c, f = np.array(got), np.array(c), np.array(f)
        assert np.array_equal(got[kind == 0], c[kind == 0])
        assert np.array_equal(got[kind == 1], f[kind == 1])
    chosen = np.array(pick[0])
    assert not chosen[kind == 2].any()
    assert 0.1 < chosen[kind == 0].mean() < 0.99 and 0.1 < chosen[kind == 1].mean() < 0.99
    # the analog lanes' event probability: the model's, per (ray, tmax, skip)
    t_np, s_np = np.array(tmax), np.array(skip)
    p = np.empty(n)
    for r in range(M):
        for t in np.unique(t_np[r * R:(r + 1) * R]):
            tau = optical_depth(gs, o[r], d[r], 0.0, float(t))
            for sk in (0xFFFFFFFF, 3, 7):
                lane = np.arange(r * R, (r + 1) * R)
                lane = lane[(t_np[lane] == t) & (s_np[lane] == sk)]
                p[lane] = 1 - np.exp(-(tau.sum() - (tau[sk] if sk < len(gs) else 0.0)))
    an = kind == 1
    z = (chosen[an] - p[an]).sum() / np.sqrt(np.sum(p[an] * (1 - p[an])))
    assert abs(z) < 4.0, z
