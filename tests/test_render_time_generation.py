"""Render-time generation (``mi_shellnoise/regions.py``, ``mitsuba/pool.py``, ``mitsuba/pager.py``):
a region's lists are a function of the lattice alone, a render from a pool far smaller than
the shell is the all-resident render bit for bit, the pool stays within its budget, and the
regions generated are only those walks reached."""
from __future__ import annotations

import numpy as np
import pytest

import mitsuba as mi

mi.set_variant("llvm_ad_rgb")
import mi_shellnoise.mitsuba  # noqa: E402,F401

from mi_shellnoise import regions, scene as scene_mod  # noqa: E402
from mi_shellnoise.model import cells as cells_mod  # noqa: E402
from mi_shellnoise.model.gaussian import GaussianSet  # noqa: E402
from mi_shellnoise.mitsuba.pool import paged_tracer  # noqa: E402
from mi_shellnoise.mitsuba.render import scene_dict  # noqa: E402

RINGS = """
[mesh]
shape = "sphere"
radius = 1.2
subdivisions = 3
[shell]
cell_size = 0.07
impulses_per_cell = 2.0
seed = 5
height = [0.0, 0.01]
[[shell.kernel]]
offset = [0.0, 0.0, 0.012]
scales = [0.008, 0.006, 0.01]
mass = 2.0e-4
colour = [0.9, 0.4, 0.2]
[[shell.kernel]]
offset = [0.0, 0.0, 0.03]
scales = [0.01, 0.006, 0.0]
mass = 1.5e-4
colour = [0.3, 0.8, 0.2]
[fields]
colour = ["0.6 + 0.4 * sin(9 * x)", "1.0", "0.8"]
[camera]
origin = [0.0, 0.8, 4.0]
target = [0.0, 0.0, 0.0]
fov_y = 38.0
resolution = [24, 24]
"""


@pytest.fixture(scope="module")
def shell(tmp_path_factory):
    """A small shell of volumetric and flat kernels with a colour field: (scene, source,
    every Gaussian in the source's local coordinates)."""
    path = tmp_path_factory.mktemp("rtg") / "shell.toml"
    path.write_text(RINGS)
    sc = scene_mod.load(str(path))
    d = regions.definition(sc)
    V = np.asarray(d.mesh.vertices)
    centre = 0.5 * (V.min(0) + V.max(0))
    gs = sc.noise().gaussians()
    local = GaussianSet(gs.mean - centre, gs.frame, gs.scale, gs.mass, gs.colour,
                        gs.truncation, gs.impulse)
    return sc, regions.ProceduralSource(d, centre), local


def cell_lists(batch):
    """{(region, brick, cell): the means of its list, in order}."""
    out = {}
    for row in range(len(batch.cells)):
        k = batch.brick_region[row]
        recs = batch.gs.mean[batch.rec_start[k]:batch.rec_start[k + 1]]
        items = batch.items[batch.item_start[k]:batch.item_start[k + 1]]
        for c in np.nonzero(batch.cells[row, :, 1] > batch.cells[row, :, 0])[0]:
            s0, s1 = batch.cells[row, c]
            out[(int(batch.regions[k]), int(batch.brick_local[row]), int(c))] = \
                recs[items[s0:s1]].round(12).tolist()
    return out


def test_cells_of_boxes_are_the_shells_cells(shell):
    sc, src, _ = shell
    p = sc.params()
    full = cells_mod.shell_cells(sc.load_mesh(), p.cell_size, p.height)
    rng = np.random.default_rng(2)
    pick = full.ijk[rng.choice(len(full), 12)]
    lo, hi = pick - rng.integers(0, 3, (12, 3)), pick + rng.integers(0, 3, (12, 3))
    got = src.mesh.cells_in_boxes(lo, hi)
    want = np.zeros(len(full), bool)
    for a, b in zip(lo, hi):
        want |= np.all((full.ijk >= a) & (full.ijk <= b), 1)
    assert len(got) == np.count_nonzero(want) > 20
    for f in ("ijk", "slot", "P_local", "N", "face", "bary", "distance", "cut"):
        assert np.array_equal(getattr(got, f), getattr(full, f)[want]), f


def test_generated_regions_list_what_the_whole_shell_lists(shell):
    """The procedural source's regions, generated from the cells near each, hold the lists
    the explicit source (every Gaussian of the shell, expanded at once) gives: cell for
    cell, in the same order; and a region's lists do not depend on the batch it is built
    in."""
    sc, src, local = shell
    lat = regions.choose_lattice(src)
    occ = src.occupied(lat)
    proc = regions.build(src, lat, occ)
    ex = regions.ExplicitSource(local)
    whole = regions.build(ex, lat, ex.occupied(lat))
    a, b = cell_lists(proc), cell_lists(whole)
    assert len(a) > 500 and a == b
    one = regions.build(src, lat, occ[len(occ) // 2:len(occ) // 2 + 1])
    assert all(a[k] == v for k, v in cell_lists(one).items())


def render(src, sc, budget, spp=2, seed=0, kind="shellnoise_ea", **props):
    integ = mi.load_dict({"type": kind, **props})
    integ.set_source(src, budget)
    centre = src.centre
    scene = mi.load_dict(scene_dict(sc.camera, 1, centre, {
        "sun": {"type": "directional", "direction": [0.3, -1.0, -0.4],
                "irradiance": {"type": "rgb", "value": [2.0, 2.0, 2.0]}}}
        if kind != "shellnoise_ea" else None))
    img = np.array(mi.render(scene, integrator=integ, spp=spp, seed=seed))
    return img, integ.tracer.grid.pool


@pytest.mark.parametrize("kind", ["shellnoise_ea", "shellnoise_lit"])
def test_tiny_pool_renders_the_all_resident_image(shell, kind):
    """A pool that holds a fraction of the regions the render needs (it evicts and
    regenerates as its lanes need them) gives the image of a pool that holds every region,
    to the last bit, and never holds more than its budget."""
    sc, src, _ = shell
    sc = sc.with_camera(resolution=(16, 16))
    props = {} if kind == "shellnoise_ea" else {"albedo": mi.ScalarColor3f(0.8, 0.8, 0.8),
                                                "max_depth": 3}
    big, pool_big = render(src, sc, 1 << 30, kind=kind, **props)
    assert pool_big.stats["evicted"] == 0 and big.max() > 0.05
    # (a lit path's shadow rays and bounces cross the whole shell: it needs more at once)
    budget = pool_big.used_bytes() // (4 if kind == "shellnoise_ea" else 2)
    small, pool = render(src, sc, budget, kind=kind, **props)
    assert pool.stats["evicted"] > 0
    assert pool.nbytes() <= budget and pool.stats["peak bytes"] <= budget
    assert np.array_equal(small, big)


def test_path_tracer_with_a_tiny_pool(shell):
    """``shellnoise_path`` in a scene with a surface, a sun and the sky (shadow rays walked
    after the loop, paths run again from their camera ray): the same image from a pool
    half the size the render needs."""
    sc, src, _ = shell
    sc = sc.with_camera(resolution=(16, 16))

    def shot(budget):
        noise = mi.load_dict({"type": "shellnoise", "albedo": mi.ScalarColor3f(0.8, 0.8, 0.8)})
        noise.set_source(src, budget)
        scene = mi.load_dict(scene_dict(sc.camera, 1, src.centre, {
            "noise": noise, "sky": {"type": "constant", "radiance": 0.3},
            "sun": {"type": "directional", "direction": [0.3, -1.0, -0.4],
                    "irradiance": {"type": "rgb", "value": [2.0, 2.0, 2.0]}},
            "ball": {"type": "sphere", "radius": 0.55, "bsdf": {"type": "diffuse"}}}))
        integ = mi.load_dict({"type": "shellnoise_path", "max_depth": 4})
        return np.array(mi.render(scene, integrator=integ, spp=2, seed=3)), \
            noise.tracer.grid.pool
    big, pool_big = shot(1 << 30)
    small, pool = shot(pool_big.used_bytes() // 2)
    assert pool.stats["evicted"] > 0 and np.all(np.isfinite(small))
    assert np.array_equal(small, big)


def test_render_time_and_upfront_images_agree(shell):
    """Render-time generation draws another lattice than the grid of the expanded
    Gaussians (its cells and list orders, so its random numbers): the images differ by
    noise only. Per pixel, the mean of 8 renders of each agrees within 4.5 standard errors
    everywhere and the image means within 3."""
    sc, src, local = shell
    paged = np.stack([render(src, sc, 1 << 30, seed=s)[0] for s in range(8)])
    integ = mi.load_dict({"type": "shellnoise_ea"})
    integ.set_gaussians(local)
    scene = mi.load_dict(scene_dict(sc.camera, 1, src.centre))
    upfront = np.stack([np.array(mi.render(scene, integrator=integ, spp=2, seed=100 + s))
                        for s in range(8)])
    d = paged.mean(0) - upfront.mean(0)
    se = np.sqrt((paged.var(0, ddof=1) + upfront.var(0, ddof=1)) / 8) + 1e-6
    assert np.abs(d / se).max() < 4.5
    m_se = np.sqrt((paged.mean((1, 2, 3)).var(ddof=1) + upfront.mean((1, 2, 3)).var(ddof=1))
                   / 8)
    assert abs(paged.mean() - upfront.mean()) < 3 * m_se + 1e-6


def test_only_regions_walks_reach_are_generated(shell):
    """A camera that sees part of the shell: the regions generated are fewer than those
    the mesh could hold, and each holds Gaussians; the pool's log counts them."""
    sc, src, _ = shell
    narrow = sc.with_camera(resolution=(8, 8), fov_y_deg=8.0)
    _, pool = render(src, narrow, 1 << 30)
    assert 0 < pool.stats["regions generated"] < 0.5 * len(pool.occupied)
    assert pool.stats["gaussians generated"] > 0
    assert set(pool.resident) <= set(int(r) for r in pool.occupied)
