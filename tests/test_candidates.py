"""The candidate lists (mi_shellnoise/candidates.py): every Gaussian whose truncated support
touches a cell is listed in it, one whose support box misses the cell is not, and both
renderers' grids (the Dr.Jit bricks, the realtime ray march's dense lists) are these lists."""
import numpy as np
import pytest

from mi_shellnoise import candidates
from mi_shellnoise.model.gaussian import GaussianSet


def random_set(n=80, seed=0, truncation=3.0):
    rng = np.random.default_rng(seed)
    scale = rng.uniform(0.02, 0.3, (n, 3))
    scale[::4, 2] = 0.0                                     # sheets: flat supports
    frame = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0] * rng.uniform(0.5, 2.0, (n, 1, 3))
    return GaussianSet(rng.normal(0, 1, (n, 3)), frame, scale, rng.uniform(0.01, 0.1, n),
                       rng.uniform(0, 1, (n, 3)), truncation=truncation)


def support_points(gs, k=400, seed=1):
    """(N, k, 3) points of each truncated ellipsoid: on its surface and inside it."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(len(gs), k, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    u[:, k // 2:] *= rng.uniform(0, 1, (len(gs), k - k // 2, 1)) ** (1 / 3)
    ms = gs.frame * gs.scale[:, None, :]
    return gs.mean[:, None, :] + gs.truncation * np.einsum("nij,nkj->nki", ms, u)


def lists_of(start, items):
    return [set(items[start[c]:start[c + 1]].tolist()) for c in range(len(start) - 1)]


def build(gs, cell):
    lo, hi = candidates.support_boxes(gs.mean, gs.frame, gs.scale, gs.truncation)
    origin, res = candidates.lattice(lo, hi, cell)
    c0, c1 = candidates.cell_ranges(lo, hi, origin, cell, res)
    g, ijk = candidates.pairs(c0, c1)
    return lo, hi, origin, res, g, ijk


@pytest.mark.parametrize("cell", [0.07, 0.25, 0.9])
def test_a_gaussian_is_listed_in_every_cell_its_support_touches(cell):
    gs = random_set()
    lo, hi, origin, res, g, ijk = build(gs, cell)
    start, items = candidates.dense_lists(g, ijk, res)
    lists = lists_of(start, items)
    pts = support_points(gs)
    cells = np.floor((pts - origin) / cell).astype(np.int64)
    assert np.all(cells >= 0) and np.all(cells < res)       # the lattice covers every support
    for n in range(len(gs)):
        for c in set(candidates.linear(cells[n], res).tolist()):
            assert n in lists[c], (n, c)


def test_a_gaussian_is_listed_only_where_its_support_box_meets_the_cell():
    gs = random_set(seed=3)
    cell = 0.2
    lo, hi, origin, res, g, ijk = build(gs, cell)
    lists = lists_of(*candidates.dense_lists(g, ijk, res))
    ii = np.stack(np.meshgrid(*[np.arange(r) for r in res], indexing="ij"), -1).reshape(-1, 3)
    c_lo = origin + ii * cell
    c_hi = c_lo + cell
    for n in range(len(gs)):
        meets = np.all((lo[n] <= c_hi) & (hi[n] >= c_lo), axis=1)
        listed = np.array([n in lists[c] for c in candidates.linear(ii, res)])
        # listed iff the closed box meets the closed cell, up to a face shared exactly
        assert np.all(meets[listed]), n
        strict = np.all((lo[n] < c_hi - 1e-12) & (hi[n] > c_lo + 1e-12), axis=1)
        assert np.all(listed[strict]), n
    # the bound is conservative but not loose: the box is the ellipsoid's own (its extreme
    # points along each axis reach the box's faces)
    pts = support_points(gs, k=20000)
    assert np.allclose(pts.min(1), lo, atol=0.02 * (hi - lo).max())
    assert np.allclose(pts.max(1), hi, atol=0.02 * (hi - lo).max())
    assert np.all(pts.min(1) >= lo - 1e-12) and np.all(pts.max(1) <= hi + 1e-12)


def test_bricks_hold_the_dense_lists():
    gs = random_set(seed=5)
    lo, hi, origin, res, g, ijk = build(gs, 0.05)
    start, items = candidates.dense_lists(g, ijk, res)
    brick = 8
    slot, offsets, bitems, counts = candidates.brick_lists(g, ijk, res, brick)
    rb = (res + brick - 1) // brick
    assert np.sum(slot != candidates.EMPTY) < len(slot)     # some bricks empty: sparse storage
    # every cell, in dense order (x fastest): its brick's slot and its index in the bricks
    ii = np.stack(np.meshgrid(*[np.arange(r) for r in res], indexing="ij"), -1)
    ii = ii.transpose(2, 1, 0, 3).reshape(-1, 3)
    assert np.array_equal(candidates.linear(ii, res), np.arange(len(ii)))
    s = slot[candidates.linear(ii // brick, rb)]
    empty = s == candidates.EMPTY
    n_dense = np.diff(start)
    assert np.all(n_dense[empty] == 0)
    i = s.astype(np.int64) * brick ** 3 + candidates.linear(ii % brick, (brick, brick))
    n_brick = np.where(empty, 0, offsets[np.where(empty, 0, i) + 1].astype(np.int64)
                       - offsets[np.where(empty, 0, i)])
    assert np.array_equal(n_brick, n_dense)
    first = np.repeat(offsets[np.where(empty, 0, i)].astype(np.int64), n_brick)
    rank = np.arange(n_brick.sum()) - np.repeat(np.cumsum(n_brick) - n_brick, n_brick)
    assert np.array_equal(bitems[first + rank], items)          # same lists, same order
    assert counts.max() == np.diff(start).max()


class _Spy:
    """Records what the shared builder returned while a renderer builds its grid."""

    def __init__(self, monkeypatch):
        self.out = {}
        for name in ("pairs", "dense_lists", "brick_lists"):
            f = getattr(candidates, name)

            def wrapped(*a, _f=f, _n=name, **k):
                r = _f(*a, **k)
                self.out[_n] = r
                return r
            monkeypatch.setattr(candidates, name, wrapped)


class _Ctx:
    class Buffer:
        def __init__(self, data):
            self.data, self.size = bytes(data), len(data)

    def buffer(self, data):
        return self.Buffer(data)


def test_the_realtime_march_grid_is_these_lists(monkeypatch):
    from realtime import gaussians, raymarch
    gs = random_set(seed=7)
    spy = _Spy(monkeypatch)
    R, s = gaussians.orthonormal_frames(gs)
    s = np.sqrt(s ** 2 + 0.01 ** 2)                  # a filter's dilation
    cell = 2 * float(np.median(candidates.support_half(R, s, gs.truncation).max(1)))
    grid = raymarch.CellGrid(_Ctx(), gs.mean, R, s, gs.truncation, 0.0, cell)
    start, items = spy.out["dense_lists"]
    assert grid.start.data == start.tobytes() and grid.entries.data == items.tobytes()
    # and they hold the property on the renderer's own grid: every dilated support's points
    lists = lists_of(np.frombuffer(grid.start.data, np.uint32),
                     np.frombuffer(grid.entries.data, np.uint32))
    pts = support_points(gs, k=200)
    cells = np.clip(np.floor((pts - grid.lo) / grid.c).astype(np.int64), 0, grid.dims - 1)
    for n in range(len(gs)):
        for c in set(candidates.linear(cells[n], grid.dims).tolist()):
            assert n in lists[c]


def test_the_mitsuba_grid_is_these_lists(monkeypatch):
    pytest.importorskip("mitsuba")
    import mi_shellnoise.mitsuba  # noqa: F401  (libLLVM before the LLVM backend starts)
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    from mi_shellnoise.mitsuba.grid import BRICK, CandidateGrid
    gs = random_set(seed=9)
    spy = _Spy(monkeypatch)
    grid = CandidateGrid(gs, centre=(0.5, 0.0, -0.25))
    slot, offsets, items, _ = spy.out["brick_lists"]
    assert np.array_equal(np.array(grid.brick_slot), slot)
    assert np.array_equal(np.array(grid.offsets), offsets)
    assert np.array_equal(np.array(grid.items), items)
    # every support's points (relative to the centre) lie in cells that list the Gaussian
    pts = support_points(gs, k=200) - np.array([0.5, 0.0, -0.25])
    cells = np.floor((pts - grid.lo) / grid.cell).astype(np.int64)
    assert np.all(cells >= 0) and np.all(cells < grid.res)
    rb = (grid.res + BRICK - 1) // BRICK
    for n in range(len(gs)):
        for c3 in np.unique(cells[n], axis=0):
            s = slot[candidates.linear(c3 // BRICK, rb)]
            assert s != candidates.EMPTY
            i = int(s) * BRICK ** 3 + candidates.linear(c3 % BRICK, (BRICK, BRICK))
            assert n in items[offsets[i]:offsets[i + 1]]


@pytest.mark.parametrize("cell", [0.07, 0.25])
def test_cells_outside_the_support_are_dropped_only_where_no_support_point_lies(cell):
    """``outside_support`` (the Dr.Jit grid drops these pairs) never drops a cell that holds a
    point of the truncated ellipsoid, and does drop box corners (non-orthogonal frames and
    sheets included; sheets are never dropped)."""
    gs = random_set(seed=11)
    lo, hi, origin, res, g, ijk = build(gs, cell)
    out = candidates.outside_support(gs.mean, gs.frame, gs.scale, gs.truncation, g, ijk,
                                     origin, cell)
    assert 0.05 * len(g) < out.sum() < len(g)
    assert not out[gs.flat[g]].any()
    pts = support_points(gs, k=1000)
    cells = np.floor((pts - origin) / cell).astype(np.int64)
    lin = candidates.linear(ijk, res)
    for n in range(len(gs)):
        touched = set(candidates.linear(cells[n], res).tolist())
        dropped = set(lin[(g == n) & out].tolist())
        assert not (touched & dropped), (n, touched & dropped)


def test_projected_gradient_normal_drops_more_cells(monkeypatch):
    """The third separating normal (a few projected-gradient steps towards the cell's point
    nearest the mean in the support's metric) drops cells the two fixed normals keep, and
    only cells whose nearest point is outside the support (checked with 300 steps)."""
    gs = random_set(seed=12)
    lo, hi, origin, res, g, ijk = build(gs, 0.07)
    args = (gs.mean, gs.frame, gs.scale, gs.truncation, g, ijk, origin, 0.07)
    out = candidates.outside_support(*args)
    monkeypatch.setattr(candidates, "PROJECTED_STEPS", 0)
    out0 = candidates.outside_support(*args)
    assert not (out0 & ~out).any() and out.sum() > out0.sum()
    new = out & ~out0                                 # the third normal's drops
    g, ijk = g[new], ijk[new]
    M = np.linalg.inv(gs.frame[g]) / gs.scale[g][:, :, None]
    A = np.einsum("eki,ekj->eij", M, M)
    c, h, mu = origin + (ijk + 0.5) * 0.07, 0.035, gs.mean[g]
    p = np.clip(mu, c - h, c + h)
    for _ in range(300):
        p = np.clip(p - np.einsum("eij,ej->ei", A, p - mu) / np.linalg.eigvalsh(A)[:, -1:],
                    c - h, c + h)
    q = np.einsum("ei,eij,ej->e", p - mu, A, p - mu)
    assert (q > gs.truncation ** 2).all()
