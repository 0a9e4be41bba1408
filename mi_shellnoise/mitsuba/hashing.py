"""Dr.Jit twin of ``model.hashing`` (docs/MODEL.md s5): the PCG hash of every impulse.

Same names, same definitions, bit for bit (tests/test_mitsuba_twins.py checks the golden
values of ``model.hashing``). Arguments are Dr.Jit arrays of the current variant
(``mi.UInt32`` / ``mi.Int32``); integer products wrap mod 2^32 as in numpy's uint32.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

MUL, INC, MUL2 = 747796405, 2891336453, 277803737
TWO_M24 = 2.0 ** -24


def pcg(v):
    """PCG-RXS-M-XS hash of ``mi.UInt32`` values."""
    v = mi.UInt32(v)
    s = v * MUL + INC
    w = ((s >> ((s >> 28) + 4)) ^ s) * MUL2
    return (w >> 22) ^ w


def as_u32(i):
    """Signed ``mi.Int32`` cell index -> the bits of its two's complement."""
    return dr.reinterpret_array(mi.UInt32, mi.Int32(i))


def cell_key(i, j, k, seed):
    """Per-cell key from signed integer cell coordinates and the global seed."""
    h = pcg(mi.UInt32(seed))
    h = pcg(h + as_u32(i))
    h = pcg(h + as_u32(j))
    return pcg(h + as_u32(k))


def rand_u32(key, n):
    """The n-th uint32 of the stream with ``key``."""
    return pcg(mi.UInt32(key) ^ pcg(mi.UInt32(n)))


def layer_key(key, layer):
    """Key of layer ``layer`` of a cell: its key for layer 0, else rand_u32(key, 2^31 + layer)."""
    key = mi.UInt32(key)
    layer = mi.UInt32(layer)
    return dr.select(layer == 0, key, rand_u32(key, layer + (1 << 31)))


def rand01(x):
    """uint32 -> uniform in [0, 1) on a 2^-24 lattice (exact in float32)."""
    return mi.Float(mi.UInt32(x) >> 8) * TWO_M24
