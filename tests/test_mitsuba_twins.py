"""Dr.Jit twins (mi_shellnoise.mitsuba.hashing / .gaussian) against the numpy model."""
import numpy as np
import pytest

import mi_shellnoise.mitsuba  # noqa: F401  (points Dr.Jit at a usable libLLVM first)
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")

from mi_shellnoise.model import hashing, gaussian  # noqa: E402
from mi_shellnoise.mitsuba import hashing as dhash  # noqa: E402
from mi_shellnoise.mitsuba import gaussian as dgauss  # noqa: E402


def test_hash_golden_values():
    keys = list(hashing.GOLDEN_PCG)
    assert np.array(dhash.pcg(mi.UInt32(keys))).tolist() == [hashing.GOLDEN_PCG[k] for k in keys]
    cells = list(hashing.GOLDEN_CELL_KEY)
    i, j, k, s = (mi.Int32([c[n] for c in cells]) for n in range(4))
    got = np.array(dhash.cell_key(i, j, k, mi.UInt32(s))).tolist()
    assert got == [hashing.GOLDEN_CELL_KEY[c] for c in cells]
    rk = list(hashing.GOLDEN_RAND_U32)
    got = np.array(dhash.rand_u32(mi.UInt32([a for a, _ in rk]), mi.UInt32([b for _, b in rk])))
    assert got.tolist() == [hashing.GOLDEN_RAND_U32[x] for x in rk]
    sk = list(hashing.GOLDEN_LAYER_KEY)
    got = np.array(dhash.layer_key(mi.UInt32([a for a, _ in sk]), mi.UInt32([b for _, b in sk])))
    assert got.tolist() == [hashing.GOLDEN_LAYER_KEY[x] for x in sk]


def test_hash_bulk_bit_identical():
    rng = np.random.default_rng(0)
    ijk = rng.integers(-2**31, 2**31, (3, 100000))
    seed = rng.integers(0, 2**32, 100000, dtype=np.uint64).astype(np.uint32)
    ref = hashing.cell_key(*ijk, seed)
    got = np.array(dhash.cell_key(*(mi.Int32(v.astype(np.int32)) for v in ijk), mi.UInt32(seed)))
    assert np.array_equal(got, ref)
    n = rng.integers(0, 1000, 100000).astype(np.uint32)
    u = hashing.rand_u32(ref, n)
    assert np.array_equal(np.array(dhash.rand_u32(mi.UInt32(ref), mi.UInt32(n))), u)
    assert np.array_equal(np.array(dhash.rand01(mi.UInt32(u))), hashing.rand01(u).astype(np.float32))


def random_set(n, rng, flat=0, cond=None):
    R = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0]
    sc = rng.uniform(0.05, 0.3, (n, 3))
    sc[:flat, 2] = 0.0
    if cond:
        sc[:, 2] = sc[:, 0] / np.sqrt(cond)
    return gaussian.GaussianSet(rng.normal(0, 0.3, (n, 3)), R, sc, rng.uniform(0.1, 1, n),
                                rng.uniform(0, 1, (n, 3)))


def dr_along(gs, o, d):
    rec = dgauss.GaussianRecords(gs, centre=(0, 0, 0))
    idx = mi.UInt32(np.arange(len(gs)))
    W, mean, sz, pref, _ = rec.gather(idx)
    P = lambda v: mi.Vector3f(*[np.full(len(gs), x, np.float32) for x in v])  # noqa: E731
    return dgauss.along_ray(W, mean, sz, pref, P(o), P(d), gs.truncation)


@pytest.mark.parametrize("case", ["volumetric", "sheets", "cond1e8"])
def test_along_ray_matches_numpy(case):
    rng = np.random.default_rng(3)
    gs = random_set(300, rng, flat=300 if case == "sheets" else 0,
                    cond=1e8 if case == "cond1e8" else None)
    for _ in range(5):
        o = rng.normal(0, 2, 3) + [0, 0, 3]
        d = -o / np.linalg.norm(o) + rng.normal(0, 0.1, 3)
        d /= np.linalg.norm(d)
        ref = gaussian.along_ray(gs, o, d)
        got = dr_along(gs, o, d)
        hit = ref.line > 0
        assert np.array_equal(np.array(got.line) > 0, hit) or \
            np.mean((np.array(got.line) > 0) != hit) < 0.01     # boundary of the support
        both = hit & (np.array(got.line) > 0)
        for k in ("t_c", "sigma", "w", "line"):
            a, b = getattr(ref, k)[both], np.array(getattr(got, k))[both]
            scale = np.abs(a).max() + 1e-30
            tol = 2e-3 if k == "w" else 1e-4
            assert np.all(np.abs(a - b) <= tol * np.maximum(np.abs(a), 1e-3 * scale)), k
        t0, t1 = ref.t_c - 0.1, ref.t_c + 0.05
        tau_ref = ref.optical_depth(t0, t1)
        tau = np.array(got.optical_depth(mi.Float(t0.astype(np.float32)),
                                         mi.Float(t1.astype(np.float32))))
        assert np.all(np.isfinite(tau))
        assert np.all(np.abs(tau - tau_ref) <= 1e-3 * tau_ref + 1e-5 * tau_ref.max() + 1e-12)


def test_along_ray_grazing_sheet_finite():
    """A ray grazing a sheet (1e-6 rad to 0) and a ray in its plane: finite, capped."""
    gs = gaussian.GaussianSet([[0, 0, 0]], [np.eye(3)], [[0.1, 0.1, 0.0]], [1.0], [[1, 1, 1]])
    for ang in (1e-3, 1e-6, 0.0):
        d = np.array([np.cos(ang), 0, -np.sin(ang)])
        o = np.array([-1.0, 0, np.sin(ang) * 1.0 / max(np.cos(ang), 1e-12) * 1.0])
        got = dr_along(gs, o, d)
        tau = np.array(got.optical_depth(mi.Float(-10.0), mi.Float(10.0)))
        assert np.all(np.isfinite(tau)) and np.all(tau >= 0) and np.all(tau <= dgauss.TAU_MAX)
        assert np.exp(-tau[0]) < 1e-2   # a grazing ray through a sheet's centre is opaque
