"""Strands as curves: segments and radii from the Gaussians, chaining per impulse, the Mitsuba
file format (Mitsuba loads it and its rays hit the strand where the radius says), the
``export curves`` command, and the curve baseline scene (Mitsuba ``path`` + ``hair``)."""
import subprocess
import sys

import numpy as np
import pytest

from mi_shellnoise import curves
from mi_shellnoise.model.gaussian import GaussianSet
from mi_shellnoise.scene import example_scene, loads


def rot(axis_to):
    """An orthonormal frame whose first column is axis_to."""
    a = np.asarray(axis_to, float) / np.linalg.norm(axis_to)
    b = np.cross(a, [0.0, 0.0, 1.0] if abs(a[2]) < 0.9 else [1.0, 0.0, 0.0])
    b /= np.linalg.norm(b)
    return np.stack([a, b, np.cross(a, b)], 1)


def bspline_ends(P):
    """Where a uniform cubic B-spline of control points P starts and ends."""
    return (P[0] + 4 * P[1] + P[2]) / 6, (P[-3] + 4 * P[-2] + P[-1]) / 6


def test_one_gaussian_is_one_segment_along_its_long_axis():
    a = np.array([0.3, 0.4, 0.866])
    a /= np.linalg.norm(a)
    gs = GaussianSet([[1.0, 2.0, 3.0]], [rot(a)], [[0.5, 0.02, 0.08]], [1.0], [[1, 1, 1]])
    cv = curves.strands(gs)
    assert len(cv) == 1 and list(cv.counts) == [3]
    assert np.allclose(cv.points, [[1, 2, 3] - 1.0 * a, [1, 2, 3], [1, 2, 3] + 1.0 * a])
    assert np.allclose(cv.radius, np.sqrt(0.02 * 0.08))
    P, R, start = cv.control_points("bspline")
    assert list(start) == [0, 5]
    s, e = bspline_ends(P)
    assert np.allclose(s, cv.points[0]) and np.allclose(e, cv.points[-1])
    lin = curves.strands(gs, length_sigmas=3.0, radius_scale=0.5)
    assert np.allclose(lin.points[-1], [1, 2, 3] + 1.5 * a)
    assert np.allclose(lin.radius, 0.5 * np.sqrt(0.02 * 0.08))


def test_impulse_gaussians_chain_root_to_tip_and_break_when_not_aligned():
    z = np.eye(3)[:, [2, 0, 1]]                      # long axis (first column) = +z
    # impulse 0: root and tip along +z (listed tip first); impulse 1: an L shape
    gs = GaussianSet([[0, 0, 0.6], [0, 0, 0.2], [2, 0, 0], [2, 0.5, 0.5]],
                     [z, z, z, rot([0, 1, 0])], [[0.1, 0.01, 0.01]] * 4, [1] * 4,
                     [[1, 1, 1]] * 4, impulse=[0, 0, 1, 1])
    cv = curves.strands(gs)
    assert list(cv.counts) == [4, 3, 3]
    first = cv.points[:4]
    assert np.allclose(first[:, :2], 0) and np.all(np.diff(first[:, 2]) > 0)
    assert np.isclose(first[0, 2], 0.0) and np.isclose(first[-1, 2], 0.8)


def test_file_round_trip_and_mitsuba_hits_the_strand_at_its_radius(tmp_path):
    import mi_shellnoise.mitsuba  # noqa: F401
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    z = np.eye(3)[:, [2, 0, 1]]
    gs = GaussianSet([[0, 0, 0], [1, 0, 0]], [z, z], [[0.5, 0.04, 0.01], [0.5, 0.09, 0.01]],
                     [1, 1], [[1, 1, 1]] * 2)
    cv = curves.strands(gs)
    for kind in curves.KINDS:
        f = tmp_path / f"c_{kind}.txt"
        info = curves.write(str(f), cv, kind)
        P, R, start = curves.read(str(f))
        P0, R0, s0 = cv.control_points(kind)
        assert np.allclose(P, P0, rtol=1e-6, atol=1e-7) and np.allclose(R, R0, rtol=1e-5)
        assert list(start) == list(s0) and info["curves"] == 2
        assert "\n\n" in f.read_text() and not f.read_text().endswith("\n\n")
        scene = mi.load_dict({"type": "scene", "s": {"type": SHAPE[kind], "filename": str(f)}})
        for x, r in ((0.0, 0.02), (1.0, 0.03)):       # sqrt(0.04 * 0.01), sqrt(0.09 * 0.01)
            ray = mi.Ray3f(mi.Point3f(x, -5.0, 0.1), mi.Vector3f(0, 1, 0))
            si = scene.ray_intersect(ray)
            assert bool(si.is_valid()[0])
            assert abs(si.t[0] - (5.0 - r)) < 2e-3, (kind, x, si.t[0], 5 - r)
    assert not list(tmp_path.glob(".curves.*"))


SHAPE = {"bspline": "bsplinecurve", "linear": "linearcurve"}


def sh(*args):
    return subprocess.run([sys.executable, "-m", "mi_shellnoise", *args],
                          capture_output=True, text=True, timeout=300)


def test_export_curves_command(tmp_path):
    out = tmp_path / "fur.txt"
    r = sh("export", "curves", example_scene("explicit"), "-o", str(out), "--kind", "linear")
    assert r.returncode == 0, r.stderr
    assert "curves (linear)" in r.stdout and out.stat().st_size > 0
    P, R, start = curves.read(str(out))
    assert len(start) - 1 == int(r.stdout.split(": ")[1].split()[0])
    assert np.all(R > 0) and np.all(np.isfinite(P))
    bad = tmp_path / "bad.toml"
    bad.write_text("[shel]\n")
    r = sh("export", "curves", str(bad), "-o", str(tmp_path / "x.txt"))
    assert r.returncode == 2 and "bad.toml" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x.txt").exists()


FUR = """
[mesh]
shape = "sphere"
radius = 1.0
subdivisions = 2
[shell]
cell_size = 0.2
impulses_per_cell = 8.0
height = [0.0, 0.0]
[[shell.kernel]]
offset = [0.0, 0.0, 0.05]
scales = [0.004, 0.004, 0.04]
mass = 1e-4
colour = [0.9, 0.8, 0.7]
[camera]
origin = [0.0, 0.5, 4.0]
target = [0.0, 0.0, 0.0]
resolution = [16, 16]
[material]
albedo = 1.0
phase = {type = "hair", eumelanin = 0.3, pheomelanin = 0.1, longitudinal_roughness = 0.25}
[[object]]
name = "floor"
shape = "plane"
size = [10.0, 10.0]
translate = [0.0, -1.1, 0.0]
[environment]
radiance = [0.3, 0.3, 0.3]
[[light]]
type = "directional"
direction = [-0.3, -1.0, -0.4]
irradiance = 2.0
"""


def test_curve_baseline_scene_renders_the_shot(tmp_path):
    import mi_shellnoise.mitsuba  # noqa: F401
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    from mi_shellnoise.commands.export import export_curves
    from mi_shellnoise.mitsuba import curve_baseline
    sc = loads(FUR, str(tmp_path / "fur.toml"))
    f = tmp_path / "fur.txt"
    export_curves(sc, str(f))
    d = curve_baseline.baseline_scene(sc, str(f), spp=16)
    assert d["fur"]["bsdf"] == {**d["fur"]["bsdf"], "type": "hair", "eumelanin": 0.3,
                                "pheomelanin": 0.1, "longitudinal_roughness": 0.25}
    assert {"body", "object_floor", "environment", "light0"} <= set(d)
    img = np.array(mi.render(mi.load_dict(d)))
    assert np.all(np.isfinite(img)) and img.shape == (16, 16, 3)
    no_fur = np.array(mi.render(mi.load_dict({k: v for k, v in d.items() if k != "fur"})))
    assert img[6:10, 6:10].mean() > 0.02                    # the lit ball and its fur
    assert not np.allclose(img, no_fur, atol=1e-3)          # the strands are drawn
    assert no_fur[0, 0].mean() == pytest.approx(0.3, rel=1e-3)   # the sky in a corner


@pytest.mark.slow
def test_bench_production_quick(tmp_path):
    """The bench runs both renderers in their own processes and prints the table."""
    scene = tmp_path / "fur.toml"
    scene.write_text(FUR)
    r = sh("bench", "production", str(scene), "--quick", "--out", str(tmp_path / "b"))
    assert r.returncode == 0, r.stderr
    assert "| 64x64 | ours (procedural) |" in r.stdout and "curves + hair (path)" in r.stdout
    assert "target (ours" not in r.stdout                    # only printed at 256x256
    assert (tmp_path / "b" / "side-by-side-64.png").stat().st_size > 0
