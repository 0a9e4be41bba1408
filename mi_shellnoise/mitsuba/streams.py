"""Every random number the Mitsuba renderers draw inside their kernels, by name.

The renderers draw no number from a Mitsuba sampler inside a loop (a sampler in loop state
makes Dr.Jit fall back to slow evaluated loops): each lane has a 32-bit key, and number n of
a key is ``uniform(key, n)`` (the project's hash, docs/HASH.md). A number depends on the
lane's key and its name alone, never on the lane, the packet or the order of paths, which is
why a render is the same image whatever order its paths run in (``ShellNoisePath``'s packet
order) and farm renders are bit-identical to local ones.

**Keys.** ``lane_key``: two sampler dimensions, drawn outside any loop. ``vertex_key(lane,
depth)``: the key of a path's vertex at ``depth`` (``shellnoise_path`` at every depth;
``shellnoise_lit`` uses the lane key itself for the camera vertex and ``vertex_key`` for its
bounces, depth >= 1). ``walk_key(key, j)``: the walk of noise j along a segment (the
``shellnoise_path`` loop), the walk of noise j along a shadow ray or last segment (from a
``shadow_key`` or ``last_key``), and the in-cell draw of event j of ``shellnoise_ea``.
Derived keys are pcg(key + offset): within one key the offsets are distinct (``GOLDEN`` odd:
every depth < 2^32; ``SPLIT`` a multiple of 4, ``SHADOW`` and ``LAST`` odd), so two streams of
one vertex never share a key; keys of different vertices can meet only by a collision of the
32-bit hash.

**Counters on a key** (``STREAMS``, by kind of key: first counter and how many; ``ranges``
evaluates them at the bounds below and ``tests/test_streams.py`` proves them disjoint):

* a walk (``tracer``): ``CELL`` + n, one number per grid cell the walk passes
  (``segment_event``, ``transmittance``; ``sample_event`` with e events: n events + e);
  ``IN_CELL`` + 3 i + (0, 1, 2) for candidate i of the event cell (``sample_in_cell``);
* a vertex (``path_loop``): ``LIGHT`` (the emitter sample of a noise vertex, 2 numbers;
  ``LIGHT_SURFACE`` of a surface vertex), ``PHASE`` + ``PATH_PHASE`` (the phase sample),
  ``BSDF`` (3), ``CHOICE`` (which vertex continues), ``ROULETTE``, ``SHEET_ENTRY`` and
  ``SHEET_NEXT`` (the depth of an event in a sheet's slab), ``OFFSET`` (a hair event's offset
  across the strand), ``FIRE`` + j (whether noise j fires, scenes with several noises);
* ``shellnoise_lit`` draws a vertex's numbers (``LIGHT``, ``PHASE`` + 0 to 3, ``LIT_OFFSET``)
  from the key its walk uses, so there walk and vertex counters share one key; in the path
  tracer each walk has its own key.

The bounds: a walk passes at most ``MAX_WALK_CELLS`` cells (the candidate grid has at most
4096 + 1 cells per axis, ``grid.CandidateGrid``; a 3D-DDA passes one cell per step),
``shellnoise_ea`` draws at most ``MAX_EVENTS`` events per ray (it refuses more), at most
``MAX_NOISES`` noises, and cell lists of up to ``MAX_LIST`` (349 525) candidates keep the
in-cell numbers below ``LIGHT``; past that (a grid cell holding more Gaussians), the last
candidates of a ``shellnoise_lit`` walk reuse numbers of its light sample.

The impulses' own streams (the model's hash keyed per shell cell, ``impulses.py``) are the
model's, specified in docs/HASH.md.
"""
from __future__ import annotations

import mitsuba as mi

from . import hashing

# key derivations: pcg(key + offset)
GOLDEN = 0x9E3779B9            # step between the vertex keys of successive depths
SPLIT = 0x68E31DA4             # step between the walk keys of noises (or events)
SHADOW = 0x2545F491            # a vertex's shadow ray (its light sample)
LAST = 0x1B873593              # a path's last segment, walked for its transmittance

# counters on a walk's key
CELL = 0
IN_CELL = 1 << 20
# counters on a vertex's key
LIGHT = 1 << 21
LIGHT_SURFACE = LIGHT + 2
PHASE = 1 << 22
PATH_PHASE = (0, 1, 5, 6)      # the path tracer's phase numbers, after PHASE
BSDF = PHASE + 2
CHOICE = 1 << 23
ROULETTE = CHOICE + 1
SHEET_ENTRY = CHOICE + 2
SHEET_NEXT = CHOICE + 3
OFFSET = CHOICE + 4
LIT_OFFSET = CHOICE
FIRE = CHOICE + 8

# bounds of what the code reaches (see the module docstring)
MAX_WALK_CELLS = 3 * (4096 + 1)
MAX_EVENTS = 64
MAX_LIST = (LIGHT - IN_CELL) // 3
MAX_NOISES = 1 << 16


def lane_key(sampler, active=True):
    """A 32-bit per-lane key from two sampler dimensions (drawn outside any loop)."""
    hi = mi.UInt32(sampler.next_1d(active) * 65536.0)
    lo = mi.UInt32(sampler.next_1d(active) * 65536.0)
    return hashing.pcg((hi << 16) | lo)


def uniform(key, n):
    """Counter-based uniform number n of a lane's key, in (0, 1]: the project's hash, cheap
    inside loops."""
    return hashing.rand01(hashing.rand_u32(key, n)) + 2.0 ** -25


def vertex_key(lane, depth):
    """The key of a path's vertex at ``depth``."""
    return hashing.pcg(lane + depth * GOLDEN)


def walk_key(key, j):
    """The key of the walk of noise (or event) j from ``key``."""
    return hashing.pcg(key + ((j * SPLIT) & 0xFFFFFFFF))


def shadow_key(key):
    """The key of a vertex's shadow ray (its walks: ``walk_key`` of it)."""
    return hashing.pcg(key + SHADOW)


def last_key(key):
    """The key of a path's last segment walked for T only (its walks: ``walk_key``)."""
    return hashing.pcg(key + LAST)


# The streams of each kind of key: (name, first counter, how many: an int or a function
# of the bounds b of what the code reaches)
STREAMS = {
    "path vertex": (                    # vertex_key(lane, depth) of shellnoise_path
        ("light sample, noise vertex", LIGHT, 2),
        ("light sample, surface vertex", LIGHT_SURFACE, 2),
        *((f"phase sample u{i + 1}", PHASE + p, 1) for i, p in enumerate(PATH_PHASE)),
        ("BSDF sample", BSDF, 3),
        ("vertex choice", CHOICE, 1),
        ("roulette", ROULETTE, 1),
        ("sheet entry depth", SHEET_ENTRY, 1),
        ("sheet next event", SHEET_NEXT, 1),
        ("strand offset", OFFSET, 1),
        ("noise j fires", FIRE, lambda b: b["noises"]),
    ),
    "path walk": (                      # walk_key(vertex key, j): noise j along a segment
        ("cells", CELL, lambda b: b["cells"]),
        ("in-cell event", IN_CELL, lambda b: 3 * b["candidates"]),
    ),
    "shadow walk": (                    # walk_key(shadow_key or last_key, j): roulette of T
        ("cells", CELL, lambda b: b["cells"]),
    ),
    "lit vertex": (                     # the lane key (camera) or vertex_key (bounces)
        ("cells", CELL, lambda b: b["cells"]),
        ("in-cell event", IN_CELL, lambda b: 3 * b["candidates"]),
        ("light sample", LIGHT, 2),
        ("phase sample", PHASE, 4),
        ("strand offset", LIT_OFFSET, 1),
    ),
    "ea lane": (                        # the lane key: the walk's e events
        ("cells x events", CELL, lambda b: b["cells"] * b["events"]),
    ),
    "ea event": (                       # walk_key(lane key, e): event e in its cell
        ("in-cell event", IN_CELL, lambda b: 3 * b["candidates"]),
    ),
}


def ranges(cells=MAX_WALK_CELLS, events=MAX_EVENTS, candidates=MAX_LIST, noises=MAX_NOISES):
    """{key kind: [(stream name, first counter, end)]} for walks of up to ``cells`` cells,
    ``events`` events per ray, cell lists of ``candidates`` entries and ``noises`` noises."""
    b = {"cells": cells, "events": events, "candidates": candidates, "noises": noises}
    return {kind: [(name, first, first + (n(b) if callable(n) else n))
                   for name, first, n in streams] for kind, streams in STREAMS.items()}
