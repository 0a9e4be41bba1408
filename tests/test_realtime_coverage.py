"""Every realtime method covers the pixels that `sorted` covers on dense fur: the fur bunny
(400k strands, slow) and a dense, folded shell (a bumpy 20k-triangle sphere with fur, the
default run), at the methods' default knobs. Dense shells give raymarch lists of thousands of
Gaussians per cell, so a ray of the fur bunny needs far more than llvmpipe's 65535 loop
iterations per shader invocation: the march must resume over several passes instead of
stopping silently (the folded shell, smaller, is marched with a smaller per-pass budget to
take the same resumable path)."""
import os

import numpy as np
import pytest
import trimesh

from mi_shellnoise import scene as scene_mod

pytest.importorskip("moderngl")
from realtime.renderer import METHODS, Renderer  # noqa: E402

SCENES = os.path.join(os.path.dirname(__file__), "..", "validation", "scenes")
FUR = """
[mesh]
file = "{mesh}"
[shell]
cell_size = 0.06
impulses_per_cell = 6.6
seed = 3
height = [0.0, 0.004]
weight = [0.6, 1.0]
bend_jitter = 12.0
scale_jitter = 0.1
[[shell.kernel]]
offset = [0.0, 0.0, 0.011]
scales = [0.0035, 0.0035, 0.009]
mass = 3.0e-4
colour = [0.55, 0.36, 0.22]
[[shell.kernel]]
offset = [0.0, 0.0, 0.028]
scales = [0.0025, 0.0025, 0.008]
mass = 1.5e-4
colour = [0.85, 0.72, 0.55]
[fields]
orientation = [0.0, -1.0, 0.0]
bend = 35.0
[camera]
origin = [1.5, 2.0, 9.0]
target = [0.0, 0.0, 0.0]
fov_y = 34.0
resolution = [48, 48]
[render]
background = [0.08, 0.08, 0.1]
"""


def dense_mesh(path):
    """A bumpy sphere of 20480 triangles (radius about 1, folds deeper than h): dragon-like
    density of fur without a mesh file."""
    m = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    v = np.asarray(m.vertices)
    bump = 1 + 0.25 * np.sin(5 * v[:, 0]) * np.sin(4 * v[:, 1] + 1) * np.cos(6 * v[:, 2])
    trimesh.Trimesh(v * bump[:, None], m.faces, process=False).export(path)


def render_all(sc):
    r = Renderer(sc.noise(), sc.camera, sc.background)
    out, stats = {}, {}
    for m in METHODS:
        out[m] = r.render(m, measured=False)   # the code's defaults: a renderer property
        stats[m] = r.last_stats
        assert np.isfinite(out[m]).all(), m
    r.release()
    return out, stats


def check_coverage(out):
    ref = out["sorted"][..., 3]
    solid, dense = ref > 0.05, ref > 0.5
    empty = ref < 1e-4
    assert solid.sum() > 200
    for m, img in out.items():
        base = ref
        a = img[..., 3]
        missed = solid & (a < 0.01)
        if m == "instancing":    # opaque shapes of each kernel's coverage, point-sampled: a
            # pixel is hit or not, as often as sorted's opacity says (over the solid region)
            hit, want = float(a[solid].mean()), float(base[solid].mean())
            assert abs(hit / want - 1) < 0.1, (m, hit, want)
        else:
            assert missed.sum() == 0, (m, int(missed.sum()), int(solid.sum()))
        assert (empty & (a > 0.05)).sum() <= 0.01 * empty.sum(), m
    # raymarch matches sorted on the revealage (the same pixel footprint; exact up to the order
    # of kernels along the ray, sorted's by centre, raymarch's by bin)
    assert np.abs(out["raymarch"][..., 3] - ref)[ref > 0.05].mean() < 0.02


@pytest.fixture(scope="module")
def fur_bunny():
    sc = scene_mod.load(os.path.join(SCENES, "fur_bunny.toml")).with_camera(resolution=(48, 48))
    return render_all(sc)


@pytest.mark.slow              # about a minute of CPU: the folded shell below is its fast twin
def test_every_method_covers_the_fur_bunny(fur_bunny):
    out, stats = fur_bunny
    check_coverage(out)
    # the rays needed more than one pass of the loop budget: the resumable path ran
    assert stats["raymarch"]["passes"]["raymarch"]["passes"] > 1


def test_every_method_covers_a_dense_folded_shell(tmp_path, monkeypatch):
    from realtime import raymarch
    dense_mesh(str(tmp_path / "dense.obj"))
    (tmp_path / "dense.toml").write_text(FUR.format(mesh="dense.obj").replace(
        "origin = [1.5, 2.0, 9.0]", "origin = [0.75, 1.0, 4.5]"))
    monkeypatch.setattr(raymarch, "BUDGET", 4000)     # its rays need several passes of it
    out, stats = render_all(scene_mod.load(str(tmp_path / "dense.toml")))
    check_coverage(out)
    assert stats["raymarch"]["passes"]["raymarch"]["passes"] > 1
