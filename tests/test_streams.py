"""The renderers' random-number streams (``mitsuba/streams.py``): on every kind of key the
counter ranges are disjoint for the largest walks the code can make, derived keys never share
an offset, the walks' bounds hold, and no Mitsuba module draws a number except by a name of
``streams``."""
import ast
import glob
import itertools
import os

import numpy as np
import pytest

import mi_shellnoise.mitsuba  # noqa: F401  (libLLVM before the LLVM backend starts)
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")
mi_shellnoise.mitsuba.register()

from mi_shellnoise.mitsuba import streams  # noqa: E402
from mi_shellnoise.model.gaussian import GaussianSet  # noqa: E402

MITSUBA = os.path.join(os.path.dirname(streams.__file__))


@pytest.mark.parametrize("kind", list(streams.STREAMS))
def test_counter_ranges_are_disjoint(kind):
    """At the bounds (walks of ``MAX_WALK_CELLS`` cells, ``MAX_EVENTS`` events, cell lists of
    ``MAX_LIST`` candidates, ``MAX_NOISES`` noises), and so for every depth, noise index j
    and candidate index below them (the ranges grow with the bounds), no two streams of a
    key share a counter, and every counter fits 32 bits."""
    rs = streams.ranges()[kind]
    for (na, a0, a1), (nb, b0, b1) in itertools.combinations(rs, 2):
        assert a1 <= b0 or b1 <= a0, f"{kind}: {na} [{a0}, {a1}) meets {nb} [{b0}, {b1})"
    assert all(0 <= a < b <= 2 ** 32 for _, a, b in rs)
    # one more candidate per cell than MAX_LIST would reach the light sample on lit's key
    if kind == "lit vertex":
        over = dict((n, (a, b)) for n, a, b in
                    streams.ranges(candidates=streams.MAX_LIST + 1)[kind])
        assert over["in-cell event"][1] > over["light sample"][0]


def test_derived_keys_never_share_an_offset():
    """pcg(key + offset): the depth step is odd (distinct for every depth < 2^32), the noise
    step a multiple of 4 but not of 8 (j SPLIT distinct mod 2^32 for every j < 2^30: every
    noise), the shadow and last-segment offsets odd (never a j SPLIT) and distinct."""
    assert streams.GOLDEN % 2 == 1
    assert streams.SPLIT % 4 == 0 and streams.SPLIT % 8 != 0
    assert streams.SHADOW % 2 == 1 and streams.LAST % 2 == 1
    assert streams.SHADOW != streams.LAST
    j = np.arange(streams.MAX_NOISES, dtype=np.uint64)
    offsets = (j * streams.SPLIT) % 2 ** 32
    assert len(np.unique(offsets)) == len(j) and offsets[0] == 0


def test_walk_key_of_many_noises():
    """``walk_key`` wraps j SPLIT mod 2^32 (a fourth noise's product does not fit 32 bits),
    and keeps the keys of the first three noises as they were (pcg(key + j SPLIT))."""
    from mi_shellnoise.mitsuba import hashing
    key = mi.UInt32(12345, 678)
    for j in range(3):
        assert np.array_equal(np.array(streams.walk_key(key, j)),
                              np.array(hashing.pcg(key + j * streams.SPLIT)))
    ks = np.stack([np.array(streams.walk_key(key, j)) for j in range(8)])
    assert len(np.unique(ks[:, 0])) == 8


@pytest.mark.parametrize("extent", [(2000.0, 0.0, 0.0), (500.0, 500.0, 0.0),
                                    (300.0, 300.0, 300.0)])
def test_a_walk_passes_at_most_max_walk_cells(extent):
    """The grid has at most 4096 + 1 cells per axis however far apart its Gaussians are (a
    line, a plane, a cube), so a 3D-DDA walk, one cell per step, passes at most
    ``MAX_WALK_CELLS``."""
    from mi_shellnoise.mitsuba.grid import CandidateGrid
    n = 64
    t = np.linspace(0, 1, n)[:, None]
    mean = t * np.asarray(extent)
    gs = GaussianSet(mean, np.tile(np.eye(3), (n, 1, 1)), np.full((n, 3), 0.01),
                     np.full(n, 1e-3), np.full((n, 3), 0.5))
    g = CandidateGrid(gs)
    assert g.res.max() <= 4097 and g.res.sum() <= streams.MAX_WALK_CELLS, g.res


def test_ea_refuses_more_events_than_the_streams_hold():
    with pytest.raises(Exception, match="shellnoise_ea: events: expected 1 to 64"):
        mi.load_dict({"type": "shellnoise_ea", "events": streams.MAX_EVENTS + 1})


def _literals(tree):
    """Integer constants of a module (the values of its ``a << b`` with literal operands too)."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, int) \
                and not isinstance(node.value, bool):
            yield node.value, node.lineno
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.LShift) and \
                isinstance(node.left, ast.Constant) and isinstance(node.right, ast.Constant):
            yield node.left.value << node.right.value, node.lineno


DRAWS = {"uniform", "pcg", "rand_u32", "rand01"}


def _drawing_functions(tree):
    """The module's outermost functions that draw numbers (call one of ``DRAWS``)."""
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.Lambda)) and any(
                isinstance(c, ast.Call) and getattr(c.func, "id", getattr(c.func, "attr", None))
                in DRAWS for c in ast.walk(node)):
            yield node


def test_no_module_writes_a_stream_of_its_own():
    """No Mitsuba module but ``streams`` holds a key offset as a literal, nor a counter
    offset in a function that draws numbers (so a new stream is added to ``streams``, where
    the disjointness test sees it)."""
    keys = {streams.GOLDEN, streams.SPLIT, streams.SHADOW, streams.LAST}
    counters = {streams.IN_CELL, streams.LIGHT, streams.PHASE, streams.CHOICE}
    allowed = {"streams.py", "hashing.py",            # the hash's own constants
               "impulses.py"}                          # the model's streams (docs/HASH.md)
    found = []
    for path in sorted(glob.glob(os.path.join(MITSUBA, "*.py"))):
        if os.path.basename(path) in allowed:
            continue
        with open(path) as f:
            tree = ast.parse(f.read())
        name = os.path.basename(path)
        found += [f"{name}:{line}: {v:#x}" for v, line in _literals(tree) if v in keys]
        for fn in _drawing_functions(tree):
            found += [f"{name}:{line}: {v:#x}" for v, line in _literals(fn)
                      if any(0 <= v - c < 16 for c in counters)]
    assert not found, found


def test_four_noises_render():
    """A scene with four noises (the fourth noise's walk key used to overflow 32 bits in the
    key offset, a Python error) renders, finite."""
    from mi_shellnoise.camera import Camera
    from mi_shellnoise.mitsuba.render import sensor_dict
    rng = np.random.default_rng(1)
    entries = {}
    for j in range(4):
        n = mi.load_dict({"type": "shellnoise"})
        m = 8
        n.set_gaussians(GaussianSet(rng.uniform(-0.3, 0.3, (m, 3)), np.tile(np.eye(3), (m, 1, 1)),
                                    np.full((m, 3), 0.1), np.full(m, 0.05), np.full((m, 3), 0.7)))
        entries[f"noise{j}"] = n
    cam = Camera(origin=(0, 0, 2.5), target=(0, 0, 0), resolution=(8, 8), fov_y_deg=35)
    sc = mi.load_dict({"type": "scene", "sensor": sensor_dict(cam), **entries,
                       "sun": {"type": "directional", "direction": [0, -1, 0]}})
    img = np.array(mi.render(sc, integrator=mi.load_dict({"type": "shellnoise_path",
                                                          "max_depth": 3}), spp=2))
    assert np.all(np.isfinite(img)) and img.max() > 0
