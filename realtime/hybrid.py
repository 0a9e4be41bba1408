"""``hybrid``: the paper's Eq. 13, closest kernel exact in front of OIT.

    L = K~(d, p_f) + (1 - alpha_f) L_oit(all kernels but p_f)

p_f: the closest kernel of the pixel whose opacity exceeds ``alpha_cut`` (default 1e-3: the
front-most visible kernel), found by a depth-tested pass (instancing.closest_pass); K~ is its
premultiplied colour (the paper writes K~ alpha_f with K~ unpremultiplied). The OIT pass
leaves p_f out, so no kernel is counted twice.
"""
from __future__ import annotations

from . import instancing, oit


def render(r, timer, ns=0, lowpass=None, weight=7, depth_unit=1.0, alpha_cut=1e-3,
           footprint="box"):
    _, ids = instancing.closest_pass(r, timer, alpha_cut, ns, lowpass, footprint=footprint)
    accum, aux = oit.accumulate(r, timer, ns, lowpass, weight, depth_unit, skip=ids,
                                footprint=footprint)
    return oit.composite(r, timer, accum, aux, ids, ns, lowpass, footprint)
