"""The hash against golden values and an independent pure-Python reference (docs/HASH.md)."""
import subprocess
import sys

import numpy as np

from mi_shellnoise.model import hashing

M32 = 0xFFFFFFFF


def py_pcg(v):
    s = (v * 747796405 + 2891336453) & M32
    w = (((s >> ((s >> 28) + 4)) ^ s) * 277803737) & M32
    return ((w >> 22) ^ w) & M32


def py_cell_key(i, j, k, seed):
    h = py_pcg(seed & M32)
    for c in (i, j, k):
        h = py_pcg((h + (c & M32)) & M32)
    return h


def test_golden_values():
    for v, out in hashing.GOLDEN_PCG.items():
        assert int(hashing.pcg(v)) == out == py_pcg(v)
    for (i, j, k, s), out in hashing.GOLDEN_CELL_KEY.items():
        assert int(hashing.cell_key(i, j, k, s)) == out == py_cell_key(i, j, k, s)
    for (key, n), out in hashing.GOLDEN_RAND_U32.items():
        assert int(hashing.rand_u32(key, n)) == out == py_pcg(key ^ py_pcg(n))
    for (key, s), out in hashing.GOLDEN_LAYER_KEY.items():
        want = key if s == 0 else py_pcg(key ^ py_pcg(2 ** 31 + s))
        assert int(hashing.layer_key(key, s)) == out == want


def test_numpy_matches_pure_python_on_random_inputs():
    rng = np.random.default_rng(5)
    v = rng.integers(0, 2 ** 32, 500, dtype=np.uint64)
    assert [int(x) for x in hashing.pcg(v.astype(np.uint32))] == [py_pcg(int(x)) for x in v]
    ijk = rng.integers(-2 ** 31, 2 ** 31, (200, 3))
    got = hashing.cell_key(ijk[:, 0], ijk[:, 1], ijk[:, 2], 99)
    assert [int(x) for x in got] == [py_cell_key(*map(int, r), 99) for r in ijk]


def test_rand01_range_and_lattice():
    x = hashing.rand01(np.array([0, 255, 256, M32], np.uint32))
    assert x[0] == 0 and x[1] == 0 and x[2] == 2 ** -24 and x[3] == 1 - 2 ** -24
    assert np.all(x.astype(np.float32).astype(np.float64) == x)   # exact in float32


def test_far_cells_have_distinct_keys():
    i = np.arange(100000, 100100)
    keys = hashing.cell_key(i, -i, i * 3, 1)
    assert len(set(keys.tolist())) == len(keys)


def test_same_hash_in_another_process():
    code = ("from mi_shellnoise.model import hashing; import numpy as np;"
            "print(int(hashing.cell_key(np.int64(123456), -7, 99, 5)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert int(out.stdout) == py_cell_key(123456, -7, 99, 5)
