"""``shellnoise bench walk``: the instrumented walk is ``Tracer.depth``'s walk (same optical
depths), its counts are what the grid lists along each ray, and the SIMD utilization follows
its definition: identical lanes use every lane, lanes alternating with rays that miss the grid
use half of them; the command prints a row per ray set."""
import argparse

import numpy as np

import mi_shellnoise.mitsuba  # noqa: F401  (libLLVM before the LLVM backend starts)
import drjit as dr
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")

from mi_shellnoise import morton  # noqa: E402
from mi_shellnoise.commands import bench_walk  # noqa: E402
from mi_shellnoise.mitsuba.data import build_tracer  # noqa: E402
from mi_shellnoise.model.gaussian import GaussianSet  # noqa: E402
from mi_shellnoise.scene import example_scene  # noqa: E402


def cluster(seed=0, n=60):
    rng = np.random.default_rng(seed)
    return GaussianSet(rng.normal(0, 0.3, (n, 3)), np.linalg.qr(rng.normal(size=(n, 3, 3)))[0],
                       rng.uniform(0.03, 0.12, (n, 3)), rng.uniform(0.05, 0.3, n),
                       rng.uniform(0, 1, (n, 3)))


def lanes(o, d):
    o, d = np.asarray(o, np.float32), np.asarray(d, np.float32)
    return (mi.Point3f(*(mi.Float(o[:, k]) for k in range(3))),
            mi.Vector3f(*(mi.Float(d[:, k]) for k in range(3))))


def test_profile_is_the_walk_of_depth_and_counts_what_the_grid_lists():
    gs = cluster()
    tr = build_tracer(gs)
    sets = bench_walk.rays(gs, np.zeros(3), 256, (0.3, 1.0, 0.2), seed=3)
    assert set(sets) == {"random", "random, sorted", "parallel", "parallel, sorted"}
    for o, d in sets.values():
        O, D = lanes(o, d)
        p = bench_walk.profile(tr, O, D)
        A = np.array(tr.depth(O, D, mi.Float(dr.inf)))
        assert np.allclose(p["depth"], A, rtol=1e-5, atol=1e-6)
        assert A.min() > 0                       # every ray starts on a Gaussian's mean
        # candidates per ray = the list lengths the DDA meets, counted apart
        n = np.array(bench_walk.dda_only(tr, O, D))
        assert p["candidates"] == n.mean() and p["candidates"] > 0
        assert 0 < p["contributing"] <= 1 and p["steps"] >= 1
        assert all(0 < p["utilization"][w] <= 1 for w in bench_walk.WIDTHS)
    # sorting permutes the rays, it does not change what they cross
    a = bench_walk.profile(tr, *lanes(*sets["parallel"]))
    b = bench_walk.profile(tr, *lanes(*sets["parallel, sorted"]))
    assert abs(a["candidates"] - b["candidates"]) < 1e-9 * a["candidates"]


def test_utilization_follows_its_definition():
    gs = cluster(1)
    tr = build_tracer(gs)
    n = 64
    same_o = np.tile([[-2.0, 0.05, 0.02]], (n, 1))
    same_d = np.tile([[1.0, 0.0, 0.0]], (n, 1))
    p = bench_walk.profile(tr, *lanes(same_o, same_d))
    assert p["candidates"] > 0
    assert all(abs(p["utilization"][w] - 1.0) < 1e-12 for w in bench_walk.WIDTHS)
    # every other lane misses the grid (starts far away, points away): half the lanes work
    o, d = same_o.copy(), same_d.copy()
    o[1::2] = [50.0, 50.0, 50.0]
    d[1::2] = [0.0, 0.0, 1.0]
    q = bench_walk.profile(tr, *lanes(o, d))
    assert all(abs(q["utilization"][w] - 0.5) < 1e-12 for w in bench_walk.WIDTHS)
    assert abs(q["candidates"] - p["candidates"] / 2) < 1e-9


def test_morton_order_is_spatial_and_the_command_prints_every_set(capsys):
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 1, (4096, 3))
    o = p[np.argsort(morton.codes(p), kind="stable")]
    # consecutive points of the Z-order are much closer than random neighbours
    assert np.median(np.linalg.norm(np.diff(o, axis=0), axis=1)) < 0.2 * np.median(
        np.linalg.norm(np.diff(p, axis=0), axis=1))
    # the command itself, on a small scene: one row per ray set
    parser = argparse.ArgumentParser()
    bench_walk.configure(parser)
    args = parser.parse_args([example_scene("explicit"), "--rays", "256", "--repeat", "1"])
    assert bench_walk.run(args) == 0
    rows = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("| ")]
    for bad in (["--rays", "0"], ["--repeat", "0"]):
        assert bench_walk.run(parser.parse_args([example_scene("explicit"), *bad])) == 2
    assert [r.split(" | ")[0][2:] for r in rows[1:]] == list(
        bench_walk.rays(cluster(), np.zeros(3), 4, (0, 1, 0), 0))
