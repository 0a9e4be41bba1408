"""The 32-bit integer hash that seeds every impulse (docs/MODEL.md s5).

This is the one definition that the Dr.Jit and GLSL ports reproduce bit for bit; the
golden values in ``GOLDEN`` (also in docs/HASH.md) pin all three.

Definition (all arithmetic on unsigned 32-bit integers, wrapping mod 2^32):

    pcg(v):      s = v * 747796405 + 2891336453
                 w = ((s >> ((s >> 28) + 4)) ^ s) * 277803737
                 return (w >> 22) ^ w
                 (PCG-RXS-M-XS, Jarzynski and Olano, JCGT 2020, "Hash Functions for GPU
                 Rendering")
    cell_key(i, j, k, seed) = pcg(pcg(pcg(pcg(seed) + u(i)) + u(j)) + u(k))
                 u(i): the two's complement bits of the signed 32-bit cell index
    rand_u32(key, n) = pcg(key ^ pcg(n))        n: the stream counter
    rand01(x)  = (x >> 8) * 2^-24               exact in float32, in [0, 1)

    layer_key(key, s) = key if s == 0 else rand_u32(key, 2^31 + s)
                 the key of layer s of a cell (cells.py: one record per surface layer)

Stream counters of a cell: n = 0 draws the impulse count; impulse j, slot q (0..15) uses
n = 1 + 16 j + q (slot meanings in ``impulses.SLOT``); counters from 2^31 key the cell's
further layers (far above the at most 1 + 16 x 64 counters of its impulses).
"""
from __future__ import annotations

import numpy as np

U32 = np.uint32
MUL, INC, MUL2 = U32(747796405), U32(2891336453), U32(277803737)
TWO_M24 = 2.0 ** -24


def pcg(v) -> np.ndarray:
    """PCG-RXS-M-XS hash of uint32 values (array in, uint32 array out)."""
    v = np.asarray(v).astype(U32, copy=False)
    with np.errstate(over="ignore"):
        s = v * MUL + INC
        w = ((s >> ((s >> U32(28)) + U32(4))) ^ s) * MUL2
    return (w >> U32(22)) ^ w


def as_u32(i) -> np.ndarray:
    """Signed cell index -> the bits of its 32-bit two's complement, as uint32."""
    return np.asarray(np.asarray(i, dtype=np.int64).astype(np.int32)).view(U32)


def cell_key(i, j, k, seed) -> np.ndarray:
    """Per-cell key from signed integer cell coordinates and the global seed."""
    with np.errstate(over="ignore"):
        h = pcg(U32(seed))
        h = pcg(h + as_u32(i))
        h = pcg(h + as_u32(j))
        return pcg(h + as_u32(k))


def rand_u32(key, n) -> np.ndarray:
    """Counter-based stream: the n-th uint32 of the cell with ``key`` (broadcasts)."""
    return pcg(np.asarray(key, dtype=U32) ^ pcg(np.asarray(n).astype(U32)))


LAYER_STREAM = 1 << 31


def layer_key(key, layer) -> np.ndarray:
    """Key of layer ``layer`` of the cell with ``key``: the cell's key for layer 0 (a cell of
    one surface keeps its impulses), else its stream at counter 2^31 + layer."""
    key = np.asarray(key, dtype=U32)
    layer = np.asarray(layer)
    return np.where(layer == 0, key, rand_u32(key, LAYER_STREAM + layer.astype(np.int64)))


def rand01(x) -> np.ndarray:
    """uint32 -> uniform in [0, 1) on a 2^-24 lattice (exact in float32 and float64)."""
    return (np.asarray(x, dtype=U32) >> U32(8)).astype(np.float64) * TWO_M24


# Golden values: inputs and outputs every port must reproduce exactly (computed with the
# pure-Python reference in tests/test_model_hashing.py, which shares no code with this module).
GOLDEN_PCG = {0: 129708002, 1: 2831084092, 0xFFFFFFFF: 3861530882, 123456789: 4272394698}
GOLDEN_CELL_KEY = {  # (i, j, k, seed) -> key
    (0, 0, 0, 0): 2368882721,
    (1, 2, 3, 7): 1882059318,
    (-1, -2, -3, 7): 2076644928,
    (10000000, -10000000, 3, 42): 2718542416,
}
GOLDEN_RAND_U32 = {(2368882721, 0): 1679859887, (2368882721, 17): 3696985297}
GOLDEN_LAYER_KEY = {(2368882721, 0): 2368882721, (2368882721, 1): 1321507056,
                    (2368882721, 3): 3648386509, (1882059318, 2): 1100849571}
