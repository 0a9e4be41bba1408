"""Candidate grid walk: the empty-brick skip lands exactly where stepping cell by cell does, and
walks with it give the closed-form optical depths of the float64 model."""
import numpy as np

import mi_shellnoise.mitsuba  # noqa: F401  (libLLVM before the LLVM backend starts)
import drjit as dr
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")

from mi_shellnoise.model.gaussian import GaussianSet  # noqa: E402
from mi_shellnoise.mitsuba.data import build_tracer  # noqa: E402
from mi_shellnoise.mitsuba.grid import CandidateGrid  # noqa: E402


def two_clusters(seed=0):
    """Gaussians in two small clusters at opposite corners: most bricks between are empty."""
    rng = np.random.default_rng(seed)
    n = 60
    centres = np.where(rng.random((n, 1)) < 0.5, -3.0, 3.0) + rng.normal(0, 0.2, (n, 3))
    return GaussianSet(centres, np.linalg.qr(rng.normal(size=(n, 3, 3)))[0],
                       rng.uniform(0.02, 0.08, (n, 3)), rng.uniform(0.01, 0.05, n),
                       rng.uniform(0, 1, (n, 3)))


def test_brick_exit_is_where_cell_steps_leave_the_brick():
    gs = two_clusters()
    g = CandidateGrid(gs)
    rng = np.random.default_rng(1)
    m = 400
    o = rng.uniform(-3, 3, (m, 3))
    d = rng.normal(size=(m, 3))
    d[:20, 1:] = 0.0                                 # axis-aligned rays too
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    O, D = mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32))
    t, t_exit, cell, t_next, t_step, step = g.dda_start(O, D, mi.Float(np.inf))
    c2, n2, t_far = g.brick_exit(cell, t_next, t_step, step)
    c, tn = mi.Vector3i(cell), mi.Vector3f(t_next)
    brick = cell >> 3
    last = mi.Float(t)
    for _ in range(8 * 3 + 1):                       # at most 22 steps leave a brick
        inside = dr.all((c >> 3) == brick)
        last = dr.select(inside, dr.min(tn), last)   # the end of the brick's last cell
        c1, n1 = g.dda_advance(c, tn, t_step, step)
        c = dr.select(inside, c1, c)
        tn = dr.select(inside, n1, tn)
    assert np.array_equal(np.array(c), np.array(c2))
    assert np.allclose(np.array(tn), np.array(n2), rtol=1e-5)
    assert np.allclose(np.array(last), np.array(t_far), rtol=1e-5)


def test_walk_depth_matches_the_model_across_empty_space():
    from mi_shellnoise.model.gaussian import optical_depth
    gs = two_clusters(2)
    tr = build_tracer(gs)
    rng = np.random.default_rng(3)
    m = 300
    o = np.tile([[-5.0, -5.0, -5.0]], (m, 1)) + rng.normal(0, 0.3, (m, 3))
    tgt = np.where(rng.random((m, 1)) < 0.5, -3.0, 3.0) + rng.normal(0, 0.3, (m, 3))
    tgt[m // 2:] = 3.0 + rng.normal(0, 0.2, (m - m // 2, 3))   # through both clusters
    d = tgt - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    A = np.array(tr.depth(mi.Point3f(*o.T.astype(np.float32)),
                          mi.Vector3f(*d.T.astype(np.float32)), mi.Float(np.inf)))
    ref = np.array([optical_depth(gs, o[i], d[i], 0.0, np.inf).sum() for i in range(m)])
    assert ref.max() > 0.5 and np.sum(ref > 1e-3) > m // 4
    assert np.allclose(A, ref, rtol=2e-4, atol=1e-5)


def test_branched_erf_gives_the_same_depths_bit_for_bit(monkeypatch):
    """``gaussian.segment_depth`` (the line form and the erf only where some lane's segment
    meets a support) is the closed form itself: depths of the nested and the queue walk
    equal, to the last bit, those of the unbranched ``along_ray(...).optical_depth``, sheets
    and volumes mixed."""
    from mi_shellnoise.mitsuba import gaussian, tracer
    gs = two_clusters(4)
    gs.scale[::3, 2] = 0.0                            # a third of them sheets
    tr = build_tracer(gs)
    rng = np.random.default_rng(5)
    m = 600
    o = np.where(rng.random((m, 1)) < 0.5, -3.0, 3.0) + rng.normal(0, 0.4, (m, 3))
    d = rng.normal(size=(m, 3))
    d[:30, 1:] = 0.0                                  # axis-aligned rays too
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    O, D = mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32))
    tmax = mi.Float(rng.uniform(0.1, 8.0, m).astype(np.float32))
    key, skip = mi.UInt32(np.arange(m, dtype=np.uint32)), dr.full(mi.UInt32, 0xFFFFFFFF, m)

    def walks():
        return (np.array(tr.depth(O, D, tmax)),
                np.array(tr.transmittance_queue(O, D, tmax, key, skip, lanes=64)))
    sparse = walks()
    monkeypatch.setattr(tracer, "segment_depth",
                        lambda W, mean, sz, pref, o, d, t0, t1, rc, active: gaussian.along_ray(
                            W, mean, sz, pref, o, d, rc).optical_depth(t0, t1))
    dense = walks()
    assert sparse[0].max() > 1.0 and np.count_nonzero(sparse[0]) > m // 4
    for a, b in zip(sparse, dense):
        assert np.array_equal(a, b)


def test_records_are_aligned_rows():
    """The 16-float rows sit on a 64-byte aligned base, also after a look-dev rewrite (from
    an aligned base Dr.Jit gathers a candidate's record as one packet; from numpy's default
    alignment it falls back to a gather per float: docs/REFERENCE.md), and the fields come
    out where ``records_numpy`` put them."""
    from mi_shellnoise.mitsuba.gaussian import GaussianRecords, packet_array, records_numpy
    gs = two_clusters(6)
    rec = GaussianRecords(gs)
    for n in range(1, 9):                             # whatever numpy's allocator returns
        assert np.from_dlpack(packet_array(np.zeros((n, 16), np.float32))).ctypes.data % 64 == 0
    rec.pref = np.array(rec.pref) * 2.0               # (the look-dev rewrite keeps it)
    assert np.from_dlpack(rec.geom).ctypes.data % 64 == 0
    idx = mi.UInt32([5, 0, 59, 17])
    r = records_numpy(gs, rec.centre)
    i = np.array(idx)
    W, mean, sz, pref, colour = rec.gather(idx)
    assert np.array_equal(np.array(mean).T, r["mean"][i])
    assert np.array_equal(np.array(sz), r["sz"][i])
    assert np.allclose(np.array(pref), 2.0 * r["pref"][i], rtol=1e-6)
    assert np.array_equal(np.array(W).transpose(2, 0, 1).reshape(-1, 9), r["W"][i])


def test_spatial_order_is_a_permutation_with_the_same_walks():
    """``spatial_order`` (Morton order of the means) permutes the set: the same Gaussians,
    consecutive ones nearer each other, and walks through it give the same optical depths
    (to float rounding: a cell's candidates are summed in another order)."""
    from mi_shellnoise.mitsuba.grid import spatial_order
    gs = two_clusters(8)
    rng = np.random.default_rng(2)
    gs = gs.subset(rng.permutation(len(gs)))          # a scrambled order
    so = spatial_order(gs)
    key = lambda s: np.lexsort(s.mean.T)
    assert np.array_equal(gs.mean[key(gs)], so.mean[key(so)])
    assert np.array_equal(gs.mass[key(gs)], so.mass[key(so)])
    step = lambda s: np.linalg.norm(np.diff(s.mean, axis=0), axis=1).mean()
    assert step(so) < 0.5 * step(gs)
    o = rng.uniform(-4, 4, (300, 3))
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    O, D = mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32))
    a = np.array(build_tracer(gs).depth(O, D, mi.Float(np.inf)))
    b = np.array(build_tracer(so).depth(O, D, mi.Float(np.inf)))
    assert a.max() > 0.1 and np.allclose(a, b, rtol=1e-5, atol=1e-7)
